//! Reaching the rendezvous store before c10d does. c10d's client retries a store that is
//! not up yet with a back-off that outlasts `distributed.timeout_s` by up to ten seconds,
//! and logs every try, and every failed name lookup, with C++ stack frames. Here a name
//! that does not exist is refused at once, and a store that does not answer is waited for
//! quietly, once said, until exactly the limit.

use super::Launch;
use anyhow::{bail, Result};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

/// Whether this process hosts the store (rank 0, unless torchrun's agent does).
pub fn hosts_store(launch: &Launch) -> bool {
    launch.rank == 0 && !launch.agent_store
}

/// The addresses of `MASTER_ADDR`. A name the resolver says does not exist fails at once;
/// a lookup that fails for now (no DNS yet, as on a cluster starting up) is retried each
/// second until `deadline`.
pub fn resolve(launch: &Launch, deadline: Instant) -> Result<Vec<SocketAddr>> {
    let target = (launch.master_addr.as_str(), launch.master_port);
    loop {
        match target.to_socket_addrs() {
            Ok(addrs) => return Ok(addrs.collect()),
            Err(_) if temporary_lookup_failure(&launch.master_addr) && Instant::now() < deadline => {
                std::thread::sleep(Duration::from_secs(1).min(deadline.saturating_duration_since(Instant::now())));
            }
            Err(e) => bail!(
                "MASTER_ADDR={} does not resolve to an address ({e}); every rank needs the address of the machine \
                 rank 0 runs on",
                launch.master_addr
            ),
        }
    }
}

/// Whether the system resolver reports a temporary failure (EAI_AGAIN) for `host`, rather
/// than a name that does not exist.
fn temporary_lookup_failure(host: &str) -> bool {
    let Ok(name) = std::ffi::CString::new(host) else {
        return false;
    };
    let mut found: *mut libc::addrinfo = std::ptr::null_mut();
    // SAFETY: `name` is NUL-terminated and outlives the call; no service or hints; the list
    // is freed once when the call made one.
    let rc = unsafe { libc::getaddrinfo(name.as_ptr(), std::ptr::null(), std::ptr::null(), &mut found) };
    if rc == 0 {
        // SAFETY: a list getaddrinfo made, freed once.
        unsafe { libc::freeaddrinfo(found) };
    }
    rc == libc::EAI_AGAIN
}

/// Waits until one of `addrs` accepts a connection (the store is up), failing at `deadline`
/// with what to check.
pub fn wait_for_store(launch: &Launch, addrs: &[SocketAddr], deadline: Instant, limit: Duration) -> Result<()> {
    loop {
        for addr in addrs {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            if TcpStream::connect_timeout(addr, left.min(Duration::from_secs(1))).is_ok() {
                return Ok(());
            }
        }
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            bail!(
                "rank {} of {}: nothing answered at {}:{} within {:.0} s (distributed.timeout_s): is rank 0 running, \
                 and are MASTER_ADDR and MASTER_PORT the same on every rank?",
                launch.rank,
                launch.world,
                launch.master_addr,
                launch.master_port,
                limit.as_secs_f64()
            );
        }
        std::thread::sleep(left.min(Duration::from_millis(250)));
    }
}

/// Where a named `MASTER_ADDR` leads ("rank0.cluster → 10.0.0.2:29500, "), for the
/// waiting message; nothing for an address given as such.
pub fn resolved(launch: &Launch, addrs: &[SocketAddr]) -> String {
    if launch.master_addr.parse::<std::net::IpAddr>().is_ok() {
        return String::new();
    }
    let list: Vec<String> = addrs.iter().map(SocketAddr::to_string).collect();
    format!("{} → {}; ", launch.master_addr, list.join(", "))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn launch(rank: usize, addr: &str, port: u16) -> Launch {
        Launch {
            rank,
            world: 2,
            local_rank: rank,
            master_addr: addr.into(),
            master_port: port,
            agent_store: false,
            restart: 0,
        }
    }

    #[test]
    fn a_name_that_does_not_exist_is_refused_at_once() {
        let start = Instant::now();
        let e = resolve(&launch(1, "no.such.host.invalid", 1), start + Duration::from_secs(30)).unwrap_err();
        assert!(e.to_string().contains("MASTER_ADDR=no.such.host.invalid does not resolve"), "{e}");
        assert!(start.elapsed() < Duration::from_secs(20), "it waited {:?}", start.elapsed());
    }

    #[test]
    fn a_store_that_never_answers_fails_at_the_limit_and_one_that_does_is_found() {
        // A port that was free a moment ago: nothing listens on it.
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let l = launch(1, "127.0.0.1", port);
        let limit = Duration::from_millis(1500);
        let start = Instant::now();
        let addrs = resolve(&l, start + limit).unwrap();
        let e = wait_for_store(&l, &addrs, start + limit, limit).unwrap_err();
        let waited = start.elapsed();
        assert!(e.to_string().contains(&format!("nothing answered at 127.0.0.1:{port}")), "{e}");
        assert!(waited >= limit && waited < limit + Duration::from_secs(5), "failed after {waited:?}");
        let store = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let l = launch(1, "127.0.0.1", store.local_addr().unwrap().port());
        let addrs = resolve(&l, Instant::now() + limit).unwrap();
        wait_for_store(&l, &addrs, Instant::now() + limit, limit).unwrap();
        assert!(hosts_store(&launch(0, "h", 1)) && !hosts_store(&l));
    }
}
