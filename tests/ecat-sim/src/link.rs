//! A virtual cable for tests: a veth pair whose far end sits in a network namespace of its own,
//! created with `ip` (root) and removed on drop. The master opens [`Link::master`] in the
//! current namespace; the segment answers on [`Link::segment`] inside [`Link::netns_path`].

use std::path::PathBuf;
use std::process::Command;
use std::sync::atomic::{AtomicU32, Ordering};

/// A veth pair and a namespace.
#[derive(Debug)]
pub struct Link {
    /// The master's end (current namespace).
    pub master: String,
    /// The segment's end (inside the namespace).
    pub segment: String,
    /// The namespace's name.
    pub netns: String,
}

fn ip(args: &[&str]) -> anyhow::Result<()> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| anyhow::anyhow!("cannot run `ip` (iproute2): {e}"))?;
    anyhow::ensure!(
        out.status.success(),
        "`ip {}` failed: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr).trim()
    );
    Ok(())
}

impl Link {
    /// Create a fresh pair (names unique to this process and call). Needs root: the error says
    /// so plainly.
    pub fn create() -> anyhow::Result<Self> {
        // SAFETY-free check for root: the effective uid.
        #[allow(unsafe_code)]
        // SAFETY: geteuid has no preconditions.
        let euid = unsafe { libc::geteuid() };
        anyhow::ensure!(
            euid == 0,
            "EtherCAT tests need root (they create a network namespace and a veth pair, and open \
             raw sockets); run the test command as root"
        );
        static NEXT: AtomicU32 = AtomicU32::new(0);
        let n = NEXT.fetch_add(1, Ordering::Relaxed);
        let tag = format!("{:x}{n:x}", std::process::id() % 0xFFFF);
        let link = Self {
            master: format!("ecm{tag}"),
            segment: format!("ecs{tag}"),
            netns: format!("trident-ecat-{tag}"),
        };
        ip(&["netns", "add", &link.netns])?;
        ip(&[
            "link",
            "add",
            &link.master,
            "type",
            "veth",
            "peer",
            "name",
            &link.segment,
        ])?;
        ip(&["link", "set", &link.segment, "netns", &link.netns])?;
        ip(&["link", "set", &link.master, "up"])?;
        ip(&["-n", &link.netns, "link", "set", &link.segment, "up"])?;
        // Nothing else talks on the cable: no IPv6 router solicitations on the master end.
        let _ = std::fs::write(
            format!("/proc/sys/net/ipv6/conf/{}/disable_ipv6", link.master),
            "1",
        );
        Ok(link)
    }

    /// The namespace as a path for [`crate::RunningSegment::spawn`].
    pub fn netns_path(&self) -> PathBuf {
        PathBuf::from(format!("/run/netns/{}", self.netns))
    }

    /// Pull the cable (`false`) or plug it back (`true`): the segment's end goes down or up,
    /// and the master's end loses or regains its carrier.
    pub fn set_up(&self, up: bool) -> anyhow::Result<()> {
        ip(&[
            "-n",
            &self.netns,
            "link",
            "set",
            &self.segment,
            if up { "up" } else { "down" },
        ])
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        let _ = ip(&["link", "del", &self.master]);
        let _ = ip(&["netns", "del", &self.netns]);
    }
}
