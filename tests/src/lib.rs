//! The harness of Trident's end-to-end tests: finds (and builds, if needed) the `trident`
//! binary of this workspace and runs it with arguments, capturing its outcome; reads what it
//! writes (CSV tables, runs' rows, `.rrd` and MCAP files through independent readers). The
//! server as a process is [`serve`], HTTP to it [`http`], the fleet's parts [`fleet`].

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

pub mod fleet;
pub mod http;
pub mod serve;

/// Parse a JSON document (a response's body, a manifest), failing with the text.
pub fn json(text: &str) -> serde_json::Value {
    serde_json::from_str(text).unwrap_or_else(|e| panic!("{e}: {text}"))
}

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

/// Run `trident` with `command_line` (arguments separated by spaces) in `dir`.
pub fn trident_line(dir: &Path, command_line: &str) -> Outcome {
    let args: Vec<&str> = command_line.split_whitespace().collect();
    trident(dir, &args)
}

/// Run `command_line` (arguments separated by spaces) and require success, returning stdout.
pub fn trident_line_ok(dir: &Path, command_line: &str) -> String {
    let o = trident_line(dir, command_line);
    assert_eq!(o.code, 0, "trident {command_line} failed: {}", o.stderr);
    o.stdout
}

/// Run `command_line` (arguments separated by spaces), require success and parse the JSON it
/// prints.
pub fn trident_json(dir: &Path, command_line: &str) -> serde_json::Value {
    json(trident_line_ok(dir, command_line).trim())
}

/// Run `command_line` (arguments separated by spaces) and require the bad-input exit (2) with
/// `needle` in the reason.
pub fn trident_bad_input(dir: &Path, command_line: &str, needle: &str) -> Outcome {
    let o = trident_line(dir, command_line);
    assert_eq!(o.code, 2, "trident {command_line} should exit 2: {o:?}");
    assert!(
        o.stderr.contains(needle),
        "trident {command_line}: stderr should name {needle:?}: {}",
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

/// openapi-spec-validator (an independent OpenAPI validator): `$TRIDENT_OPENAPI_VALIDATOR`,
/// else `openapi-spec-validator` on the PATH; a missing one fails the test saying how to get
/// it.
pub fn openapi_validator() -> PathBuf {
    let command = std::env::var_os("TRIDENT_OPENAPI_VALIDATOR")
        .map_or_else(|| PathBuf::from("openapi-spec-validator"), PathBuf::from);
    match Command::new(&command).arg("--help").output() {
        Ok(out) if out.status.success() => command,
        _ => panic!(
            "cannot run {} --help: validating the API's document needs openapi-spec-validator (pip install openapi-spec-validator==0.7.2; ./scripts/test installs it into a venv beside the build, or set TRIDENT_OPENAPI_VALIDATOR)",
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

/// What a Python reader needs, for its failures: the interpreter, and how to get what it
/// imports.
struct PythonReader<'a> {
    /// The interpreter.
    python: String,
    /// The script, under `tests/`.
    script: &'a str,
    /// What its standard error says where the interpreter lacks a package it imports.
    missing: &'a str,
    /// Why it cannot be run and how to get it (after "cannot run PYTHON (ERROR): ").
    cannot_run: String,
    /// What is missing and how to get it (after "PYTHON lacks ").
    lacks: String,
}

impl PythonReader<'_> {
    /// Run the script on `args`; its standard output, parsed.
    fn read(&self, args: &[&std::ffi::OsStr]) -> serde_json::Value {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join(self.script);
        let python = &self.python;
        let out = Command::new(python)
            .arg(&script)
            .args(args)
            .output()
            .unwrap_or_else(|e| panic!("cannot run {python} ({e}): {}", self.cannot_run));
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            !stderr.contains(self.missing),
            "{python} lacks {} ({stderr})",
            self.lacks
        );
        assert!(
            out.status.success(),
            "{} {:?} failed: {stderr}",
            self.script,
            args
        );
        serde_json::from_slice(&out.stdout)
            .unwrap_or_else(|e| panic!("{} prints no JSON ({e})", self.script))
    }
}

/// Read an `.rrd` file back with rerun's own Python SDK (`tests/rerun/read_rrd.py`): the
/// recordings it holds, per entity the rows and the `cycle` values they cover, and the event
/// texts. Fails, saying how to get it, when the SDK is missing or of another version.
pub fn read_rrd(path: &Path) -> serde_json::Value {
    let summary = PythonReader {
        python: python(),
        script: "rerun/read_rrd.py",
        missing: "No module named 'rerun'",
        cannot_run: format!("reading recordings back needs Python with rerun-sdk=={RERUN_VERSION}; ./scripts/test installs it (or set TRIDENT_PYTHON)"),
        lacks: format!("the rerun module: reading recordings back needs rerun-sdk=={RERUN_VERSION} (./scripts/test installs it into a venv beside the build; or set TRIDENT_PYTHON)"),
    }
    .read(&[path.as_os_str()]);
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

/// The PyPI packages `tests/mcap/read_mcap.py` imports.
const MCAP_PACKAGES: &str =
    "mcap==1.6.0, mcap-protobuf-support==0.6.0 and foxglove-schemas-protobuf==0.4.0";

/// A script of `tests/mcap/` on the interpreter with the `mcap` libraries.
fn mcap_script(script: &str) -> PythonReader<'_> {
    PythonReader {
        python: mcap_python(),
        script,
        missing: "No module named",
        cannot_run: format!(
            "MCAP files need Python with {MCAP_PACKAGES}; ./scripts/test installs them (or set TRIDENT_MCAP_PYTHON)"
        ),
        lacks: format!(
            "the mcap libraries: ./scripts/test installs {MCAP_PACKAGES} into a venv beside the build (or set TRIDENT_MCAP_PYTHON)"
        ),
    }
}

/// Read an MCAP file back with the PyPI `mcap` libraries (`tests/mcap/read_mcap.py`), comparing
/// its state messages with `csv` row by row when given. Fails, saying how to get them, when
/// they are missing.
pub fn read_mcap(path: &Path, csv: Option<&Path>) -> serde_json::Value {
    let mut args = vec![path.as_os_str()];
    if let Some(csv) = csv {
        args.extend([std::ffi::OsStr::new("--csv"), csv.as_os_str()]);
    }
    mcap_script("mcap/read_mcap.py").read(&args)
}

/// Rewrite an MCAP file with the PyPI `mcap` library (`tests/mcap/rewrite.py`): `args` after
/// the two paths (`flip CYCLE WORD BIT`, or `strip`); what it prints.
pub fn rewrite_mcap(from: &Path, to: &Path, args: &[&str]) -> serde_json::Value {
    let mut all = vec![from.as_os_str(), to.as_os_str()];
    all.extend(args.iter().map(std::ffi::OsStr::new));
    mcap_script("mcap/rewrite.py").read(&all)
}

/// The Python interpreter that has python-control: `$TRIDENT_CONTROL_PYTHON`, else `python3`.
pub fn control_python() -> String {
    std::env::var("TRIDENT_CONTROL_PYTHON").unwrap_or_else(|_| "python3".into())
}

/// The python-control version `tests/frf/reference.py` is pinned to (with what it requires).
pub const CONTROL_VERSION: &str = "0.10.2";
const CONTROL_PACKAGES: &str =
    "control==0.10.2, numpy==2.3.5, scipy==1.16.3 and matplotlib==3.10.8";

/// Run `tests/frf/reference.py ARGS…` (python-control's discrete closed loop, an independent
/// reference for `trident frf`): a report's path, or `--self-test`. Fails, saying how to get
/// it, when python-control is missing or of another version.
pub fn frf_reference(args: &[&std::ffi::OsStr]) -> serde_json::Value {
    let out = PythonReader {
        python: control_python(),
        script: "frf/reference.py",
        missing: "No module named",
        cannot_run: format!("the frequency response's reference needs Python with {CONTROL_PACKAGES}; ./scripts/test installs them (or set TRIDENT_CONTROL_PYTHON)"),
        lacks: format!("python-control: ./scripts/test installs {CONTROL_PACKAGES} into a venv beside the build (or set TRIDENT_CONTROL_PYTHON)"),
    }
    .read(args);
    assert_eq!(
        out["control_version"], CONTROL_VERSION,
        "the reference ran with python-control {} but is pinned to {CONTROL_VERSION} (./scripts/test installs it)",
        out["control_version"]
    );
    out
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

/// The Python interpreter that has toppra: `$TRIDENT_TOPPRA_PYTHON`, else `python3`.
pub fn toppra_python() -> String {
    std::env::var("TRIDENT_TOPPRA_PYTHON").unwrap_or_else(|_| "python3".into())
}

/// The toppra version `tests/program/reference.py` is pinned to (with what it requires).
pub const TOPPRA_VERSION: &str = "0.6.10";
const TOPPRA_PACKAGES: &str = "toppra==0.6.10, numpy==2.4.6, scipy==1.17.1 and matplotlib==3.11.2";

/// Run `tests/program/reference.py ARGS… --json` (PyPI toppra's time-optimal parametrization
/// through a Python copy of Trident's model, an independent reference for `trident program
/// time`): `check-model …`, `compare …` or `self-test`. Fails, saying how to get it, when
/// toppra is missing or of another version; fails with the reference's message when it finds a
/// disagreement.
pub fn toppra_reference(args: &[&std::ffi::OsStr]) -> serde_json::Value {
    let mut all = args.to_vec();
    all.push(std::ffi::OsStr::new("--json"));
    let out = PythonReader {
        python: toppra_python(),
        script: "program/reference.py",
        missing: "No module named",
        cannot_run: format!("the time-optimal timing's reference needs Python with {TOPPRA_PACKAGES}; ./scripts/test installs them (or set TRIDENT_TOPPRA_PYTHON)"),
        lacks: format!("toppra: ./scripts/test installs {TOPPRA_PACKAGES} into a venv beside the build (or set TRIDENT_TOPPRA_PYTHON)"),
    }
    .read(&all);
    assert_eq!(
        out["toppra_version"], TOPPRA_VERSION,
        "the reference ran with toppra {} but is pinned to {TOPPRA_VERSION} (./scripts/test installs it)",
        out["toppra_version"]
    );
    out
}
