//! The fleet's parts under test: the independent Zenoh peer (`tests/fleet/peer.py`, PyPI
//! eclipse-zenoh) and `trident fleet` as a process with its page's API.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::http::exchange;
use crate::trident_bin;

/// The eclipse-zenoh version the fleet tests' peer must have: the crate's major version.
pub const ZENOH_MAJOR: &str = "1.";

/// The Python interpreter that has the PyPI `eclipse-zenoh` package: `$TRIDENT_ZENOH_PYTHON`,
/// else `python3`.
pub fn zenoh_python() -> String {
    std::env::var("TRIDENT_ZENOH_PYTHON").unwrap_or_else(|_| "python3".into())
}

/// The independent Zenoh peer (`tests/fleet/peer.py`, PyPI eclipse-zenoh): one JSON line
/// answered per command line (see the script).
pub struct ZenohPeer {
    child: std::process::Child,
    stdin: std::process::ChildStdin,
    lines: std::io::Lines<std::io::BufReader<std::process::ChildStdout>>,
    /// What it said when ready (its zenoh version).
    pub ready: serde_json::Value,
}

/// Write a fleet key (64 hex characters) into `dir/fleet.key`; its path.
pub fn write_key(dir: &Path) -> PathBuf {
    let path = dir.join("fleet.key");
    let key: String = (0..64)
        .map(|k| char::from(b"0123456789abcdef"[(k * 7 + 3) % 16]))
        .collect();
    std::fs::write(&path, format!("{key}\n")).unwrap();
    path
}

impl ZenohPeer {
    /// A router listening on `listen` (`tcp/127.0.0.1:PORT`), or a client of `connect`; with
    /// `key_file` (the fleet's key) it signs and opens, without one it is an outsider.
    pub fn start(listen: Option<&str>, connect: Option<&str>, key_file: Option<&Path>) -> Self {
        use std::io::BufRead;
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("fleet/peer.py");
        let python = zenoh_python();
        let mut command = Command::new(&python);
        command.arg(&script);
        if let Some(l) = listen {
            command.args(["--listen", l]);
        }
        if let Some(c) = connect {
            command.args(["--connect", c]);
        }
        if let Some(k) = key_file {
            command.arg("--key-file").arg(k);
        }
        let mut child = command
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot run {python} ({e}): the fleet tests need Python with eclipse-zenoh 1.x and cryptography; ./scripts/test installs them (or set TRIDENT_ZENOH_PYTHON)"));
        let stdin = child.stdin.take().expect("stdin");
        let mut lines = std::io::BufReader::new(child.stdout.take().expect("stdout")).lines();
        let first = lines.next().and_then(Result::ok).unwrap_or_else(|| {
            panic!("{python} tests/fleet/peer.py printed nothing: are eclipse-zenoh and cryptography installed? (./scripts/test installs eclipse-zenoh==1.10.2 and cryptography into a venv beside the build; or set TRIDENT_ZENOH_PYTHON)")
        });
        let ready: serde_json::Value = serde_json::from_str(&first).expect("peer.py's ready line");
        let version = ready["zenoh"].as_str().unwrap_or_default().to_string();
        assert!(
            version.starts_with(ZENOH_MAJOR),
            "the peer has eclipse-zenoh {version}; the crate is 1.x: install eclipse-zenoh==1.10.2"
        );
        Self {
            child,
            stdin,
            lines,
            ready,
        }
    }

    /// Send one command line; its answer.
    pub fn ask(&mut self, line: &str) -> serde_json::Value {
        use std::io::Write;
        writeln!(self.stdin, "{line}").expect("writing to peer.py");
        self.stdin.flush().expect("flushing to peer.py");
        let answer = self
            .lines
            .next()
            .and_then(Result::ok)
            .unwrap_or_else(|| panic!("peer.py did not answer {line:?}"));
        serde_json::from_str(&answer).unwrap_or_else(|e| panic!("peer.py: {e}: {answer}"))
    }

    /// Kill it (a router that goes away).
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for ZenohPeer {
    fn drop(&mut self) {
        self.kill();
    }
}

/// `trident fleet` on loopback: its page's address, parsed from its banner.
pub struct FleetProcess {
    /// The child.
    pub child: std::process::Child,
    /// Where its page and API listen.
    pub addr: std::net::SocketAddr,
    /// The fleet's key file (written by it at start-up).
    pub key_file: PathBuf,
    /// The banner's `token:` line after the label (the token when it was generated).
    pub banner_token: String,
}

impl FleetProcess {
    /// Start `trident fleet` with its router on `zenoh_listen` and the token in `token_file`.
    pub fn start(dir: &Path, zenoh_listen: &str, token_file: &Path) -> Self {
        Self::start_with(dir, zenoh_listen, token_file, &[])
    }

    /// The same with more arguments.
    pub fn start_with(dir: &Path, zenoh_listen: &str, token_file: &Path, extra: &[&str]) -> Self {
        use std::io::{BufRead, BufReader};
        let mut child = Command::new(trident_bin())
            .args([
                "fleet",
                "--listen",
                "127.0.0.1:0",
                "--zenoh-listen",
                zenoh_listen,
            ])
            .arg("--token-file")
            .arg(token_file)
            .args(extra)
            .current_dir(dir)
            .stdout(std::process::Stdio::piped())
            .spawn()
            .expect("starting trident fleet");
        let mut lines = BufReader::new(child.stdout.take().expect("stdout")).lines();
        let mut addr = None;
        let mut banner_token = String::new();
        while let Some(Ok(line)) = lines.next() {
            if let Some(rest) = line.strip_prefix("Trident fleet on http://") {
                addr = rest.split_whitespace().next().and_then(|a| a.parse().ok());
            }
            if let Some(rest) = line.trim_start().strip_prefix("token:") {
                banner_token = rest.trim().to_string();
                break;
            }
        }
        std::thread::spawn(move || for _ in lines {});
        Self {
            child,
            addr: addr.expect("trident fleet printed its address"),
            key_file: dir.join("fleet.key"),
            banner_token,
        }
    }

    /// One request with `token`; (status, body).
    pub fn http(&self, token: &str, method: &str, path: &str) -> (u16, String) {
        let stream = std::net::TcpStream::connect(self.addr).expect("connect");
        let (status, bytes) = exchange(stream, token, method, path, "", "");
        (status, String::from_utf8_lossy(&bytes).into_owned())
    }
}

impl Drop for FleetProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
