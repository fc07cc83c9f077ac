//! Entering a network namespace from one thread (for the fault proxy, whose sockets must live
//! in a host's namespace). The only unsafe code of the tests: one `setns(2)` call.
#![allow(unsafe_code)]

use std::os::fd::AsRawFd;

/// Moves the calling thread (only it) into the network namespace `ns` (`ip netns` name).
pub fn enter(ns: &str) -> std::io::Result<()> {
    let file = std::fs::File::open(format!("/run/netns/{ns}"))?;
    // SAFETY: setns on a valid, open namespace file descriptor; it only changes this thread's
    // network namespace, which the caller owns for its whole life.
    let rc = unsafe { libc::setns(file.as_raw_fd(), libc::CLONE_NEWNET) };
    if rc == 0 { Ok(()) } else { Err(std::io::Error::last_os_error()) }
}
