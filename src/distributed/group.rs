//! A c10d process group (TCPStore rendezvous, Gloo for CPU tensors, NCCL for CUDA tensors
//! where built) behind the C shim in `ffi/distributed.cpp`.

use super::{rendezvous, Launch};
use crate::ffi::RawGroup;
use anyhow::{bail, Result};
use std::ffi::{c_int, c_void, CString};
use std::time::Duration;
use tch::Tensor;

/// Whether the build script compiled the c10d shim (it needs Gloo's headers).
pub const AVAILABLE: bool = cfg!(c10d);

#[cfg(c10d)]
mod sys {
    pub use crate::ffi::distributed::*;

    /// The text of the last c10d exception on this thread.
    pub fn last_error() -> String {
        crate::ffi::last_error(rmd_last_error)
    }
}

/// Without the shim no group can be made: joining fails with the reason.
#[cfg(not(c10d))]
#[allow(clippy::missing_safety_doc)]
mod sys {
    use super::*;
    use std::ffi::c_char;

    pub unsafe fn rmd_group_new(
        _: *const c_char,
        _: c_int,
        _: c_int,
        _: c_int,
        _: c_int,
        _: *const c_char,
        _: i64,
    ) -> *mut RawGroup {
        std::ptr::null_mut()
    }
    pub unsafe fn rmd_group_free(_: *mut RawGroup) {}
    pub unsafe fn rmd_has_nccl() -> c_int {
        0
    }
    pub unsafe fn rmd_all_reduce_sum(_: *mut RawGroup, _: *mut c_void) -> c_int {
        -1
    }
    pub unsafe fn rmd_broadcast(_: *mut RawGroup, _: *mut c_void, _: c_int) -> c_int {
        -1
    }
    pub unsafe fn rmd_barrier(_: *mut RawGroup) -> c_int {
        -1
    }
    pub unsafe fn rmd_all_gather_autograd(_: *mut RawGroup, _: *mut c_void) -> *mut c_void {
        std::ptr::null_mut()
    }
    pub fn last_error() -> String {
        "this build has no distributed training: Gloo's headers were missing when it was compiled \
         (apt-get install libgloo-dev, then rebuild)"
            .into()
    }
}

/// One process's membership of the group. Collectives must be called in the same order
/// on every rank; a failed one (a peer gone, a timeout) is an error, after which the group
/// is unusable.
pub struct Group {
    /// Behind a lock, so that Group is Sync by construction: whatever threads share it,
    /// its collectives run one at a time.
    raw: std::sync::Mutex<Handle>,
    rank: usize,
    world: usize,
}

struct Handle(*mut RawGroup);

// SAFETY: a c10d process group may be used from any thread, one call at a time (which
// Group's lock ensures).
unsafe impl Send for Handle {}

impl Group {
    /// Joins the group `launch` describes, waiting up to `timeout` for every rank.
    pub fn connect(launch: &Launch, timeout: Duration) -> Result<Group> {
        let host = CString::new(launch.master_addr.as_str())?;
        // torchrun restarts workers with a new attempt number; their keys must not meet the
        // failed attempt's in a store that outlives it.
        let prefix = CString::new(format!("radarmoseve/attempt_{}/", launch.restart))?;
        let deadline = std::time::Instant::now() + timeout;
        let addrs = rendezvous::resolve(launch, deadline)?;
        // Said once: the rendezvous itself prints nothing while it waits.
        eprintln!(
            "rank {} of {}: joining the process group at {}:{} ({}{}); waiting up to {:.0} s for every rank (distributed.timeout_s)",
            launch.rank,
            launch.world,
            launch.master_addr,
            launch.master_port,
            rendezvous::resolved(launch, &addrs),
            match (rendezvous::hosts_store(launch), launch.agent_store) {
                (true, _) => "this rank hosts it",
                (false, true) => "torchrun's agent hosts it",
                (false, false) => "rank 0 hosts it",
            },
            timeout.as_secs_f64()
        );
        if !rendezvous::hosts_store(launch) {
            rendezvous::wait_for_store(launch, &addrs, deadline, timeout)?;
        }
        // SAFETY: the strings outlive the call; the shim copies what it keeps.
        let raw = unsafe {
            sys::rmd_group_new(
                host.as_ptr(),
                launch.master_port as c_int,
                launch.rank as c_int,
                launch.world as c_int,
                launch.agent_store as c_int,
                prefix.as_ptr(),
                timeout.as_millis() as i64,
            )
        };
        if raw.is_null() {
            bail!(
                "rank {} of {}: cannot join the process group at {}:{}: {}",
                launch.rank,
                launch.world,
                launch.master_addr,
                launch.master_port,
                without_frames(&sys::last_error())
            );
        }
        Ok(Group { raw: std::sync::Mutex::new(Handle(raw)), rank: launch.rank, world: launch.world })
    }

    pub fn rank(&self) -> usize {
        self.rank
    }

    pub fn world(&self) -> usize {
        self.world
    }

    /// Whether CUDA tensors can go through NCCL in this build.
    pub fn has_nccl() -> bool {
        // SAFETY: a constant query.
        unsafe { sys::rmd_has_nccl() != 0 }
    }

    /// `t` becomes the element-wise sum over ranks.
    pub fn all_reduce_sum(&self, t: &mut Tensor) -> Result<()> {
        // SAFETY: `t` is a live tensor handle for the duration of the call.
        let rc = unsafe { sys::rmd_all_reduce_sum(self.raw().0, t.as_mut_ptr() as *mut c_void) };
        self.check("all-reduce", rc)
    }

    /// `t` becomes `root`'s values (same shape and kind on every rank).
    pub fn broadcast(&self, t: &mut Tensor, root: usize) -> Result<()> {
        // SAFETY: `t` is a live tensor handle for the duration of the call.
        let rc = unsafe { sys::rmd_broadcast(self.raw().0, t.as_mut_ptr() as *mut c_void, root as c_int) };
        self.check("broadcast", rc)
    }

    pub fn barrier(&self) -> Result<()> {
        // SAFETY: the handle is live until Drop.
        self.check("barrier", unsafe { sys::rmd_barrier(self.raw().0) })
    }

    /// Every rank's `t`, stacked along a new first axis, with autograd through it: the
    /// gradient reaching a rank's `t` is the sum over ranks of its slot's gradient.
    pub fn all_gather(&self, t: &Tensor) -> Result<Tensor> {
        // SAFETY: `t` is live for the call; a non-null result is a new tensor handle, owned
        // from here on by the returned Tensor.
        let out = unsafe { sys::rmd_all_gather_autograd(self.raw().0, t.as_ptr() as *mut c_void) };
        if out.is_null() {
            bail!(self.failure("all-gather"));
        }
        // SAFETY: a new tensor handle that nothing else owns.
        Ok(unsafe { Tensor::from_ptr(out as *mut _) })
    }

    /// The group's handle, held for one collective: calls from several threads queue here.
    fn raw(&self) -> std::sync::MutexGuard<'_, Handle> {
        self.raw.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    fn check(&self, what: &str, rc: c_int) -> Result<()> {
        if rc != 0 {
            bail!(self.failure(what));
        }
        Ok(())
    }

    fn failure(&self, what: &str) -> String {
        format!(
            "rank {} of {}: the {what} failed, so another rank has stopped, failed or timed out (its own \
             output says why); every rank stops here, and `--resume` continues from the last finished \
             epoch. c10d says: {}",
            self.rank,
            self.world,
            sys::last_error()
        )
    }
}

impl Drop for Group {
    fn drop(&mut self) {
        // SAFETY: made by rmd_group_new and freed once.
        unsafe { sys::rmd_group_free(self.raw().0) }
    }
}

/// A c10d error's own words, without the C++ stack frames libtorch appends to it.
fn without_frames(message: &str) -> String {
    let ends = |l: &str| l.trim_start().starts_with("Exception raised from") || l.trim_start().starts_with("frame #");
    let kept: Vec<&str> = message.lines().take_while(|l| !ends(l)).collect();
    kept.join("\n").trim().to_string()
}

#[cfg(test)]
mod tests {
    #[test]
    fn c10d_errors_lose_their_cpp_frames() {
        let raw = "The client socket has timed out after 15000ms while trying to connect to (h, 1).\n\
                   Exception raised from throwTimeoutError at /pytorch/torch/csrc/distributed/c10d/socket.cpp:1021 (most recent call first):\n\
                   frame #0: c10::Error::Error(...) + 0x98 (0x7f in libc10.so)\n";
        assert_eq!(
            super::without_frames(raw),
            "The client socket has timed out after 15000ms while trying to connect to (h, 1)."
        );
        assert_eq!(super::without_frames("plain"), "plain");
    }
}
