//! Where this process stands in a launch, read from the variables `torchrun` sets (and
//! Slurm or Kubernetes PyTorchJob scripts set the same way).

use anyhow::{bail, Context, Result};

/// One rank's place in a multi-process launch.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Launch {
    pub rank: usize,
    pub world: usize,
    /// The rank within this machine: `device: auto` puts the rank on `cuda:LOCAL_RANK`.
    pub local_rank: usize,
    pub master_addr: String,
    pub master_port: u16,
    /// torchrun's agent already hosts the rendezvous store (`TORCHELASTIC_USE_AGENT_STORE`).
    pub agent_store: bool,
    /// torchrun's restart attempt (`TORCHELASTIC_RESTART_COUNT`).
    pub restart: u32,
}

impl Launch {
    /// The launch of this process; `None` without `RANK` and `WORLD_SIZE`, or with a world
    /// of one, where nothing changes.
    pub fn from_env() -> Result<Option<Launch>> {
        Launch::from_vars(|k| std::env::var(k).ok())
    }

    pub fn from_vars(var: impl Fn(&str) -> Option<String>) -> Result<Option<Launch>> {
        let (rank, world) = match (var("RANK"), var("WORLD_SIZE")) {
            (None, None) => return Ok(None),
            (Some(r), Some(w)) => (number::<usize>("RANK", &r)?, number::<usize>("WORLD_SIZE", &w)?),
            (Some(_), None) => bail!("RANK is set but WORLD_SIZE is not: a distributed launch needs both"),
            (None, Some(_)) => bail!("WORLD_SIZE is set but RANK is not: a distributed launch needs both"),
        };
        if world == 0 || rank >= world {
            bail!("RANK = {rank} and WORLD_SIZE = {world}: the rank must be below the world size");
        }
        if world == 1 {
            return Ok(None);
        }
        let need = |k: &str| {
            var(k).with_context(|| format!("{k} is not set: a distributed launch (WORLD_SIZE = {world}) needs it"))
        };
        let master_addr = need("MASTER_ADDR")?;
        let master_port = number::<u16>("MASTER_PORT", &need("MASTER_PORT")?)?;
        // Without LOCAL_RANK, one machine is assumed.
        let local_rank = var("LOCAL_RANK").map_or(Ok(rank), |v| number("LOCAL_RANK", &v))?;
        let agent_store = var("TORCHELASTIC_USE_AGENT_STORE").as_deref() == Some("True");
        let restart = var("TORCHELASTIC_RESTART_COUNT").map_or(Ok(0), |v| number("TORCHELASTIC_RESTART_COUNT", &v))?;
        Ok(Some(Launch { rank, world, local_rank, master_addr, master_port, agent_store, restart }))
    }
}

fn number<T: std::str::FromStr>(key: &str, value: &str) -> Result<T> {
    value.trim().parse().map_err(|_| anyhow::anyhow!("{key} = `{value}`: not a valid number for {key}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    fn launch(vars: &[(&str, &str)]) -> Result<Option<Launch>> {
        let map: HashMap<String, String> = vars.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
        Launch::from_vars(|k| map.get(k).cloned())
    }

    #[test]
    fn without_the_variables_or_with_one_rank_nothing_is_distributed() {
        assert_eq!(launch(&[]).unwrap(), None);
        assert_eq!(launch(&[("RANK", "0"), ("WORLD_SIZE", "1")]).unwrap(), None);
    }

    #[test]
    fn torchruns_variables_make_a_launch() {
        let l = launch(&[
            ("RANK", "3"),
            ("WORLD_SIZE", "4"),
            ("LOCAL_RANK", "1"),
            ("MASTER_ADDR", "10.0.0.2"),
            ("MASTER_PORT", "29500"),
            ("TORCHELASTIC_USE_AGENT_STORE", "True"),
            ("TORCHELASTIC_RESTART_COUNT", "2"),
        ])
        .unwrap()
        .unwrap();
        assert_eq!((l.rank, l.world, l.local_rank, l.master_port, l.restart), (3, 4, 1, 29500, 2));
        assert!(l.agent_store);
        let plain = launch(&[("RANK", "1"), ("WORLD_SIZE", "2"), ("MASTER_ADDR", "h"), ("MASTER_PORT", "1")]);
        let plain = plain.unwrap().unwrap();
        assert_eq!(plain.local_rank, 1, "without LOCAL_RANK the launch is one machine");
        assert!(!plain.agent_store);
    }

    #[test]
    fn missing_or_malformed_variables_are_named() {
        let err = |v: &[(&str, &str)]| launch(v).unwrap_err().to_string();
        assert!(err(&[("RANK", "0")]).contains("WORLD_SIZE"));
        assert!(err(&[("RANK", "2"), ("WORLD_SIZE", "2")]).contains("below the world size"));
        assert!(err(&[("RANK", "0"), ("WORLD_SIZE", "2"), ("MASTER_PORT", "1")]).contains("MASTER_ADDR"));
        let bad_port = [("RANK", "0"), ("WORLD_SIZE", "2"), ("MASTER_ADDR", "h"), ("MASTER_PORT", "x")];
        assert!(err(&bad_port).contains("MASTER_PORT = `x`"));
    }
}
