//! The authors' own Hydra config files (`config/eve.yaml`, `config/mos.yaml` with
//! `config/model/EVE.yaml`, `MOS.yaml`), read as they are: the `defaults` list is resolved
//! from the file's folder, and the keys this project names differently or does not use are
//! mapped or checked, each with one line saying what became of it.

use anyhow::{bail, Context, Result};
use serde_yaml::{Mapping, Value};
use std::path::Path;

/// Rewrites the authors' keys in `doc` into this project's; returns one line per key
/// handled (nothing for a file of this project's own). `device_given`: an override sets
/// `device`, which then wins over the file's `gpu`.
pub(crate) fn translate(doc: &mut Value, dir: Option<&Path>, origin: &str, device_given: bool) -> Result<Vec<String>> {
    let Some(map) = doc.as_mapping_mut() else { return Ok(Vec::new()) };
    let mut lines = Vec::new();
    if let Some(defaults) = map.remove("defaults") {
        resolve_defaults(map, &defaults, dir, origin, &mut lines)?;
    }
    if let Some(gpu) = map.remove("gpu") {
        let n =
            gpu.as_u64().with_context(|| format!("{origin}: key `gpu`: expected a GPU number, got {}", show(&gpu)))?;
        if !map.contains_key("device") {
            map.insert("device".into(), format!("cuda:{n}").into());
        }
        lines.push(if device_given {
            format!("gpu = {n} left aside: the device override wins")
        } else {
            format!("gpu = {n} read as device = cuda:{n} (pass device=cpu or device=auto to change it)")
        });
    }
    if let Some(normal) = map.remove("normal") {
        match normal.as_bool() {
            Some(false) => lines.push("normal = False: the inputs are x, y, z, v (model.input_dim 4), as here".into()),
            _ => bail!(
                "{origin}: key `normal` = {}: surface normals as inputs are not supported; radar frames have none",
                show(&normal)
            ),
        }
    }
    for (key, want, meaning) in [("output_dim", 1, "the EVE head's one speed"), ("num_class", 2, "static and moving")] {
        if let Some(v) = map.remove(key) {
            if v.as_i64() != Some(want) {
                bail!("{origin}: key `{key}` = {}: this project's network has {want} ({meaning})", show(&v));
            }
            lines.push(format!("{key} = {want}: checked, {meaning}"));
        }
    }
    if map.remove("hydra").is_some() {
        lines.push("hydra: ignored; runs go to <train.out_dir>/<experiment>".into());
    }
    if let Some(d) = map.remove("description") {
        lines.push(format!("description = {}: ignored (not used by training)", show(&d)));
    }
    Ok(lines)
}

/// `defaults: [model: EVE]` → the keys of `<dir>/model/EVE.yaml` under `model:`, the
/// file's own `model:` keys winning, as Hydra composes them.
fn resolve_defaults(
    map: &mut Mapping,
    defaults: &Value,
    dir: Option<&Path>,
    origin: &str,
    lines: &mut Vec<String>,
) -> Result<()> {
    let items = defaults.as_sequence().with_context(|| format!("{origin}: key `defaults`: expected a list"))?;
    for item in items {
        if item.as_str() == Some("_self_") {
            continue;
        }
        let entry = item.as_mapping().filter(|m| m.len() == 1);
        let Some((group, name)) =
            entry.and_then(|m| m.iter().next()).and_then(|(g, n)| Some((g.as_str()?, n.as_str()?)))
        else {
            bail!("{origin}: key `defaults`: entry `{}` is not `group: name`", show(item));
        };
        if group != "model" {
            bail!("{origin}: key `defaults`: group `{group}` is not supported (only `model`)");
        }
        let file = option_file(dir.unwrap_or(Path::new(".")), group, name)
            .with_context(|| format!("{origin}: key `defaults`: entry `{group}: {name}`"))?;
        let text = std::fs::read_to_string(&file).with_context(|| {
            format!("{origin}: defaults names {group}: {name}, but {} cannot be read", file.display())
        })?;
        let mut part: Value =
            serde_yaml::from_str(&text).with_context(|| format!("{}: not valid YAML", file.display()))?;
        let part = part.as_mapping_mut().with_context(|| format!("{}: expected a mapping", file.display()))?;
        if let Some(n) = part.remove("name") {
            lines.push(format!(
                "model.name = {} (from {}): ignored; the stage chooses the network",
                show(&n),
                file.display()
            ));
        }
        let section = map.entry("model".into()).or_insert_with(|| Value::Mapping(Mapping::new()));
        let own = section.as_mapping_mut().with_context(|| format!("{origin}: key `model`: expected a mapping"))?;
        for (k, v) in part.iter() {
            if !own.contains_key(k) {
                own.insert(k.clone(), v.clone());
            }
        }
        lines.push(format!("defaults: {group}: {name} read from {}", file.display()));
    }
    Ok(())
}

/// `<dir>/<group>/<name>.yaml`, which must lie inside that group folder once links are
/// resolved, as Hydra's config search path keeps it: a name is an option of the group,
/// never a path (`../x`, `/abs/x`, or a link out of the folder are refused).
fn option_file(dir: &Path, group: &str, name: &str) -> Result<std::path::PathBuf> {
    let plain = !name.is_empty() && !name.contains(['/', '\\']) && name != "." && name != "..";
    if !plain {
        bail!("`{name}` is not an option name of {}/{group}/ (a path is not allowed)", dir.display());
    }
    let folder = dir.join(group);
    let file = folder.join(format!("{name}.yaml"));
    let (Ok(real_folder), Ok(real_file)) = (folder.canonicalize(), file.canonicalize()) else {
        return Ok(file); // missing: the read says so, naming the file
    };
    if !real_file.starts_with(&real_folder) {
        bail!("{} leads outside {} (to {}); refused", file.display(), folder.display(), real_file.display());
    }
    Ok(file)
}

/// A YAML value as it would be written in the file.
fn show(v: &Value) -> String {
    match v {
        Value::String(s) => format!("{s:?}"),
        other => serde_yaml::to_string(other).map_or_else(|_| format!("{other:?}"), |t| t.trim().to_string()),
    }
}
