//! A small harness for Trident's end-to-end tests: finds (and builds, if needed) the `trident`
//! binary of this workspace and runs it with arguments, capturing its outcome.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

/// The `trident` binary under test: `$TRIDENT_BIN` if set, else this workspace's build of it
/// (built once, with the same profile as the tests, so it is never stale).
pub fn trident_bin() -> &'static Path {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        if let Some(bin) = std::env::var_os("TRIDENT_BIN") {
            return PathBuf::from(bin);
        }
        // target/<profile>/deps/e2e-<hash> → target/<profile>/trident
        let exe = std::env::current_exe().expect("test executable path");
        let profile_dir = exe
            .parent()
            .and_then(Path::parent)
            .expect("target/<profile>")
            .to_path_buf();
        let release = profile_dir.file_name().is_some_and(|n| n == "release");
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let mut build = Command::new(cargo);
        build.args(["build", "--quiet", "-p", "trident", "--bin", "trident"]);
        if release {
            build.arg("--release");
        }
        let status = build
            .status()
            .expect("running cargo build for the trident binary");
        assert!(
            status.success(),
            "cargo build -p trident failed: the end-to-end tests need the binary"
        );
        let bin = profile_dir.join(format!("trident{}", std::env::consts::EXE_SUFFIX));
        assert!(
            bin.is_file(),
            "expected the trident binary at {}",
            bin.display()
        );
        bin
    })
}

/// The outcome of one run of the binary.
#[derive(Debug)]
pub struct Outcome {
    /// Exit code (-1 if killed by a signal).
    pub code: i32,
    /// Standard output.
    pub stdout: String,
    /// Standard error.
    pub stderr: String,
}

impl From<Output> for Outcome {
    fn from(o: Output) -> Self {
        Self {
            code: o.status.code().unwrap_or(-1),
            stdout: String::from_utf8_lossy(&o.stdout).into_owned(),
            stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
        }
    }
}

/// Run `trident ARGS…` in `dir`.
pub fn trident(dir: &Path, args: &[&str]) -> Outcome {
    Command::new(trident_bin())
        .args(args)
        .current_dir(dir)
        .output()
        .expect("running trident")
        .into()
}

/// Run and require success, returning stdout.
pub fn trident_ok(dir: &Path, args: &[&str]) -> String {
    let o = trident(dir, args);
    assert_eq!(o.code, 0, "trident {args:?} failed: {}", o.stderr);
    o.stdout
}

/// Run `command_line` (arguments separated by spaces) and require the bad-input exit (2) with
/// `needle` in the reason.
pub fn trident_bad_input(dir: &Path, command_line: &str, needle: &str) -> Outcome {
    let args: Vec<&str> = command_line.split_whitespace().collect();
    let o = trident(dir, &args);
    assert_eq!(o.code, 2, "trident {args:?} should exit 2: {o:?}");
    assert!(
        o.stderr.contains(needle),
        "trident {args:?}: stderr should name {needle:?}: {}",
        o.stderr
    );
    o
}

/// A parsed CSV: header and numeric rows.
#[derive(Debug, Clone)]
pub struct Table {
    /// Column names.
    pub header: Vec<String>,
    /// Rows of numbers.
    pub rows: Vec<Vec<f64>>,
}

impl Table {
    /// Read a numeric CSV file.
    pub fn read(path: &Path) -> Table {
        let text = std::fs::read_to_string(path)
            .unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
        let mut lines = text.lines();
        let header = lines
            .next()
            .expect("header")
            .split(',')
            .map(str::to_string)
            .collect();
        let rows = lines
            .map(|l| l.split(',').map(|v| v.parse().expect("number")).collect())
            .collect();
        Table { header, rows }
    }

    /// The values of one column.
    pub fn column(&self, name: &str) -> Vec<f64> {
        let i = self
            .header
            .iter()
            .position(|h| h == name)
            .unwrap_or_else(|| panic!("no column {name} in {:?}", self.header));
        self.rows.iter().map(|r| r[i]).collect()
    }
}

/// The schemathesis command (an independent OpenAPI fuzzer): `$TRIDENT_SCHEMATHESIS`, else
/// `schemathesis` on the PATH; a missing one fails the test saying how to get it.
pub fn schemathesis() -> PathBuf {
    let command = std::env::var_os("TRIDENT_SCHEMATHESIS")
        .map_or_else(|| PathBuf::from("schemathesis"), PathBuf::from);
    let version = Command::new(&command).arg("--version").output();
    match version {
        Ok(out) if out.status.success() => command,
        _ => panic!(
            "cannot run {} --version: fuzzing the API needs schemathesis (pip install schemathesis==4.32.5; ./scripts/test installs it into a venv beside the build, or set TRIDENT_SCHEMATHESIS)",
            command.display()
        ),
    }
}

/// The Python interpreter that has rerun's SDK: `$TRIDENT_PYTHON`, else `python3`.
pub fn python() -> String {
    std::env::var("TRIDENT_PYTHON").unwrap_or_else(|_| "python3".into())
}

/// The rerun SDK version the recordings are read back with (the Rust SDK's own version).
pub const RERUN_VERSION: &str = "0.36.3";

/// Read an `.rrd` file back with rerun's own Python SDK (`tests/rerun/read_rrd.py`): the
/// recordings it holds, per entity the rows and the `cycle` values they cover, and the event
/// texts. Fails, saying how to get it, when the SDK is missing or of another version.
pub fn read_rrd(path: &Path) -> serde_json::Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("rerun/read_rrd.py");
    let python = python();
    let out = Command::new(&python)
        .arg(&script)
        .arg(path)
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "cannot run {python} ({e}): reading recordings back needs Python with rerun-sdk=={RERUN_VERSION}; ./scripts/test installs it (or set TRIDENT_PYTHON)"
            )
        });
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !stderr.contains("No module named 'rerun'"),
        "{python} has no rerun module: reading recordings back needs rerun-sdk=={RERUN_VERSION} (./scripts/test installs it into a venv beside the build; or set TRIDENT_PYTHON)"
    );
    assert!(
        out.status.success(),
        "read_rrd.py {} failed: {stderr}",
        path.display()
    );
    let summary: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("read_rrd.py prints JSON");
    assert_eq!(
        summary["rerun_version"], RERUN_VERSION,
        "read back with rerun-sdk {} but the server links {RERUN_VERSION}",
        summary["rerun_version"]
    );
    summary
}

/// The Python interpreter that has the `mcap` libraries (`mcap`, `mcap-protobuf-support`,
/// `foxglove-schemas-protobuf`): `$TRIDENT_MCAP_PYTHON`, else `python3`.
pub fn mcap_python() -> String {
    std::env::var("TRIDENT_MCAP_PYTHON").unwrap_or_else(|_| "python3".into())
}

/// Read an MCAP file back with the PyPI `mcap` libraries (`tests/mcap/read_mcap.py`), comparing
/// its state messages with `csv` row by row when given. Fails, saying how to get them, when
/// they are missing.
pub fn read_mcap(path: &Path, csv: Option<&Path>) -> serde_json::Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("mcap/read_mcap.py");
    let python = mcap_python();
    let mut command = Command::new(&python);
    command.arg(&script).arg(path);
    if let Some(csv) = csv {
        command.arg("--csv").arg(csv);
    }
    let out = command.output().unwrap_or_else(|e| {
        panic!(
            "cannot run {python} ({e}): reading MCAP needs Python with mcap==1.6.0, mcap-protobuf-support==0.6.0 and foxglove-schemas-protobuf==0.4.0; ./scripts/test installs them (or set TRIDENT_MCAP_PYTHON)"
        )
    });
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !stderr.contains("No module named"),
        "{python} lacks the mcap libraries ({stderr}): ./scripts/test installs mcap==1.6.0, mcap-protobuf-support==0.6.0 and foxglove-schemas-protobuf==0.4.0 into a venv beside the build (or set TRIDENT_MCAP_PYTHON)"
    );
    assert!(
        out.status.success(),
        "read_mcap.py {} failed: {stderr}",
        path.display()
    );
    serde_json::from_slice(&out.stdout).expect("read_mcap.py prints JSON")
}

/// Start `tests/foxglove/watch.mjs` (the protocol's own client, @foxglove/ws-protocol) against
/// `addr`: `clients` clients for at most `seconds`, the last one stalled with `stall_last`. End
/// it and read what it saw with [`foxglove_watch_result`]. Fails, saying how to get them, when Node or the packages are
/// missing.
pub fn foxglove_watch(
    addr: std::net::SocketAddr,
    seconds: f64,
    clients: usize,
    stall_last: bool,
) -> std::process::Child {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("foxglove");
    assert!(
        dir.join("node_modules/@foxglove/ws-protocol").is_dir(),
        "tests/foxglove has no node_modules: run `npm ci` there (./scripts/test does) to get @foxglove/ws-protocol"
    );
    let mut command = Command::new("node");
    command
        .arg(dir.join("watch.mjs"))
        .arg(format!("ws://{addr}"))
        .arg(seconds.to_string())
        .arg(clients.to_string())
        .stdout(std::process::Stdio::piped());
    if stall_last {
        command.arg("--stall-last");
    }
    command.spawn().unwrap_or_else(|e| {
        panic!("cannot run node ({e}): the Foxglove tests need Node.js 18 or newer")
    })
}

/// What [`foxglove_watch`]'s clients saw, one object per client: the watch is ended now
/// (SIGTERM) if its time has not run out.
pub fn foxglove_watch_result(child: std::process::Child) -> Vec<serde_json::Value> {
    let _ = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    let out = child.wait_with_output().expect("watch.mjs");
    assert!(out.status.success(), "watch.mjs failed: {:?}", out.status);
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "watch.mjs printed no JSON ({e}): {}",
            String::from_utf8_lossy(&out.stdout)
        )
    })
}

/// (seq, mode, torques) of every whole row of the run in `run_dir` (its `samples.csv`).
pub fn run_rows(run_dir: &Path) -> Vec<(u64, String, [f64; 3])> {
    let csv = std::fs::read_to_string(run_dir.join("samples.csv")).expect("the run's samples.csv");
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().expect("a header").split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).expect(name);
    let (seq, mode, tau) = (
        col("seq"),
        col("mode"),
        [col("tau1"), col("tau2"), col("tau3")],
    );
    lines
        .filter(|l| l.split(',').count() == header.len())
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (
                f[seq].parse().expect("seq"),
                f[mode].to_string(),
                tau.map(|i| f[i].parse().expect("torque")),
            )
        })
        .collect()
}

/// An e-stop received at cycle `received` reached the recorded `rows` within two cycles: its
/// first row has torque off, and every row after it too, in e-stop.
pub fn assert_estop_recorded(rows: &[(u64, String, [f64; 3])], received: u64) {
    let (seq, _, tau) = rows
        .iter()
        .find(|(_, mode, _)| mode == "estop")
        .expect("an estop row")
        .clone();
    assert!(
        seq <= received + 2,
        "the e-stop reached the recording at cycle {seq}, received at {received}"
    );
    assert_eq!(tau, [0.0; 3], "torque off in the e-stop row");
    assert!(
        rows.iter()
            .filter(|(s, _, _)| *s >= seq)
            .all(|(_, m, t)| m == "estop" && *t == [0.0; 3]),
        "torque stays off"
    );
}

/// The eclipse-zenoh version the fleet tests' peer must have: the crate's major version.
pub const ZENOH_MAJOR: &str = "1.";

/// The Python interpreter that has the PyPI `eclipse-zenoh` package: `$TRIDENT_ZENOH_PYTHON`,
/// else `python3`.
pub fn zenoh_python() -> String {
    std::env::var("TRIDENT_ZENOH_PYTHON").unwrap_or_else(|_| "python3".into())
}

/// A port free on loopback now (for a Zenoh endpoint, which needs one named in advance).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port()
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

impl ZenohPeer {
    /// A router listening on `listen` (`tcp/127.0.0.1:PORT`), or a client of `connect`.
    pub fn start(listen: Option<&str>, connect: Option<&str>) -> Self {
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
        let mut child = command
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot run {python} ({e}): the fleet tests need Python with eclipse-zenoh 1.x; ./scripts/test installs it (or set TRIDENT_ZENOH_PYTHON)"));
        let stdin = child.stdin.take().expect("stdin");
        let mut lines = std::io::BufReader::new(child.stdout.take().expect("stdout")).lines();
        let first = lines.next().and_then(Result::ok).unwrap_or_else(|| {
            panic!("{python} tests/fleet/peer.py printed nothing: is eclipse-zenoh installed? (./scripts/test installs eclipse-zenoh==1.10.2 into a venv beside the build; or set TRIDENT_ZENOH_PYTHON)")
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
        while let Some(Ok(line)) = lines.next() {
            if let Some(rest) = line.strip_prefix("Trident fleet on http://") {
                addr = rest.split_whitespace().next().and_then(|a| a.parse().ok());
            }
            if line.trim_start().starts_with("token:") {
                break;
            }
        }
        std::thread::spawn(move || for _ in lines {});
        Self {
            child,
            addr: addr.expect("trident fleet printed its address"),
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

/// A TCP connection to `addr` from the loopback address `from`.
pub fn connect_from(from: std::net::IpAddr, addr: std::net::SocketAddr) -> std::net::TcpStream {
    use socket2::{Domain, Socket, Type};
    let socket = Socket::new(Domain::IPV4, Type::STREAM, None).expect("socket");
    socket
        .bind(&std::net::SocketAddr::new(from, 0).into())
        .unwrap_or_else(|e| panic!("bind {from}: {e}"));
    socket.connect(&addr.into()).expect("connect");
    socket.into()
}

/// Write one request on `stream` and read the whole answer (`Connection: close`); (status,
/// body bytes).
pub fn exchange(
    mut stream: std::net::TcpStream,
    token: &str,
    method: &str,
    path: &str,
    extra_headers: &str,
    body: &str,
) -> (u16, Vec<u8>) {
    use std::io::{Read, Write};
    stream
        .set_read_timeout(Some(std::time::Duration::from_secs(30)))
        .expect("timeout");
    let request = format!(
        "{method} {path} HTTP/1.1\r\nHost: localhost\r\nAuthorization: Bearer {token}\r\n{extra_headers}Content-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    stream.write_all(request.as_bytes()).expect("write");
    let mut response = Vec::new();
    stream.read_to_end(&mut response).expect("read");
    let head_end = response
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .map_or(response.len(), |i| i + 4);
    let head = String::from_utf8_lossy(&response[..head_end]);
    let status = head
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no status line in {head:?}"));
    (status, response[head_end..].to_vec())
}

/// A `trident serve` process on a free port, with its own runs directory.
pub struct ServerProcess {
    /// The child.
    pub child: std::process::Child,
    /// Where it listens.
    pub addr: std::net::SocketAddr,
    /// Its runs directory.
    pub runs_dir: PathBuf,
    /// What it printed at start-up.
    pub banner: String,
}

/// The operator token the harness starts servers with.
pub const OPERATOR_TOKEN: &str = "e2e-operator-token";
/// The viewer token the harness starts servers with.
pub const VIEWER_TOKEN: &str = "e2e-viewer-token";

impl ServerProcess {
    /// Start `trident serve` in `dir` on 127.0.0.1:0 and wait for its banner.
    pub fn start(dir: &Path) -> Self {
        Self::start_with(dir, &[], std::process::Stdio::inherit())
    }

    /// The same with more arguments, and standard error going to `stderr`.
    pub fn start_with(dir: &Path, extra: &[&str], stderr: std::process::Stdio) -> Self {
        Self::spawn(dir, extra, stderr, true)
    }

    /// [`start`](Self::start), then standard output closed once the banner is read (as when
    /// it is piped into a program that exits): the server's later prints meet a broken pipe.
    pub fn start_then_close_stdout(dir: &Path) -> Self {
        Self::spawn(dir, &[], std::process::Stdio::inherit(), false)
    }

    fn spawn(dir: &Path, extra: &[&str], stderr: std::process::Stdio, keep_stdout: bool) -> Self {
        use std::io::{BufRead, BufReader};
        let runs_dir = dir.join("runs");
        let mut child = Command::new(trident_bin())
            .args(["serve", "--listen", "127.0.0.1:0", "--runs-dir"])
            .arg(&runs_dir)
            .args(
                (!extra.contains(&"--operator-token"))
                    .then_some(["--operator-token", OPERATOR_TOKEN])
                    .into_iter()
                    .flatten(),
            )
            .args(
                (!extra.contains(&"--viewer-token"))
                    .then_some(["--viewer-token", VIEWER_TOKEN])
                    .into_iter()
                    .flatten(),
            )
            .args(extra)
            // The simulated drive's watchdog (3 periods by default) would fault these servers
            // on a shared machine's stalls (up to 100 ms); the test of the watchdog sets it.
            .args(
                (!extra.contains(&"--sim-watchdog-periods"))
                    .then_some(["--sim-watchdog-periods", "250"])
                    .into_iter()
                    .flatten(),
            )
            // Many servers run at once: each one's Foxglove view on a port of its own.
            .args(
                (!extra.contains(&"--foxglove"))
                    .then_some(["--foxglove", "127.0.0.1:0"])
                    .into_iter()
                    .flatten(),
            )
            .current_dir(dir)
            .stdout(std::process::Stdio::piped())
            .stderr(stderr)
            .spawn()
            .expect("starting trident serve");
        let stdout = child.stdout.take().expect("stdout");
        let mut lines = BufReader::new(stdout).lines();
        let mut banner = String::new();
        let mut addr = None;
        // The banner ends with the "try:" line.
        loop {
            let line = lines
                .next()
                .expect("trident serve exited before printing its banner")
                .expect("reading stdout");
            banner.push_str(&line);
            banner.push('\n');
            if let Some(rest) = line
                .strip_prefix("Trident on http://")
                .or_else(|| line.strip_prefix("Trident on https://"))
            {
                let a = rest.split_whitespace().next().expect("address");
                addr = Some(a.parse().expect("a socket address"));
            }
            if line.trim_start().starts_with("try:") {
                break;
            }
        }
        let addr = addr.expect("the banner names the address");
        if keep_stdout {
            // Keep draining stdout so the server never blocks on a full pipe.
            std::thread::spawn(move || for _ in lines {});
        } else {
            drop(lines);
        }
        Self {
            child,
            addr,
            runs_dir,
            banner,
        }
    }

    /// Where its Foxglove WebSocket server listens (`ws://` this), from the banner.
    pub fn foxglove_addr(&self) -> std::net::SocketAddr {
        self.banner
            .lines()
            .find_map(|l| l.trim_start().strip_prefix("foxglove: ws://"))
            .and_then(|rest| rest.split_whitespace().next())
            .and_then(|a| a.parse().ok())
            .unwrap_or_else(|| panic!("the banner names no Foxglove server:\n{}", self.banner))
    }

    /// One HTTP/1.1 request; (status, body).
    pub fn http(
        &self,
        method: &str,
        path: &str,
        lease: Option<&str>,
        body: Option<&str>,
    ) -> (u16, String) {
        let (status, bytes) = self.http_bytes(method, path, lease, body);
        (status, String::from_utf8_lossy(&bytes).into_owned())
    }

    /// One HTTP/1.1 request; (status, body bytes).
    pub fn http_bytes(
        &self,
        method: &str,
        path: &str,
        lease: Option<&str>,
        body: Option<&str>,
    ) -> (u16, Vec<u8>) {
        let stream = std::net::TcpStream::connect(self.addr).expect("connect");
        let lease = lease.map_or(String::new(), |l| format!("X-Lease-Id: {l}\r\n"));
        exchange(
            stream,
            OPERATOR_TOKEN,
            method,
            path,
            &lease,
            body.unwrap_or(""),
        )
    }

    /// One request on a fresh connection from the loopback address `from` (tests play
    /// several clients: 127.0.0.2, 127.0.0.3, …) with `token`; (status, body).
    pub fn http_from(
        &self,
        from: std::net::IpAddr,
        token: &str,
        method: &str,
        path: &str,
        body: Option<&str>,
    ) -> (u16, String) {
        let stream = connect_from(from, self.addr);
        let (status, bytes) = exchange(stream, token, method, path, "", body.unwrap_or(""));
        (status, String::from_utf8_lossy(&bytes).into_owned())
    }

    /// The server's resident memory now and at its peak [bytes] (`VmRSS`, `VmHWM`).
    pub fn memory(&self) -> (u64, u64) {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.child.id()))
            .expect("/proc/PID/status");
        let field = |name: &str| -> u64 {
            status
                .lines()
                .find_map(|l| l.strip_prefix(name))
                .and_then(|v| v.split_whitespace().next())
                .and_then(|kb| kb.parse::<u64>().ok())
                .map(|kb| kb * 1024)
                .unwrap_or_else(|| panic!("no {name} in /proc/PID/status"))
        };
        (field("VmRSS:"), field("VmHWM:"))
    }

    /// Send a signal to the process (e.g. "TERM", "KILL").
    pub fn signal(&self, name: &str) {
        let status = Command::new("kill")
            .args([&format!("-{name}"), &self.child.id().to_string()])
            .status()
            .expect("kill");
        assert!(status.success());
    }
}

impl Drop for ServerProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
