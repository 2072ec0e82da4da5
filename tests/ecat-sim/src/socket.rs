//! The segment's cable: the raw socket is the master crate's own (`trident_ethercat::raw_socket`,
//! plain I/O with no EtherCAT in it), and this thread's network namespace.
#![allow(unsafe_code)]

use std::io;
use std::os::fd::AsRawFd;
use std::path::Path;

pub use trident_ethercat::raw_socket::RawSocket;

/// Move the calling thread into the network namespace at `path` (e.g. `/run/netns/NAME`).
pub fn enter_netns(path: &Path) -> io::Result<()> {
    let file = std::fs::File::open(path)?;
    // SAFETY: a valid namespace fd; only this thread changes namespace.
    let rc = unsafe { libc::setns(file.as_raw_fd(), libc::CLONE_NEWNET) };
    if rc < 0 {
        return Err(io::Error::last_os_error());
    }
    Ok(())
}
