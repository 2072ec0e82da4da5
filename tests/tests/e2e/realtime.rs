//! The loop's real-time side, from outside the process: `rt-check`'s timing report, page
//! faults, the loop's CPU and scheduling policy under `trident serve`, and progress lines.

use trident_tests::serve::ServerProcess;
use trident_tests::{trident_json, trident_line};

/// `trident rt-check` at 1 ms for 1.5 s with `extra` flags; its `--json` report.
fn rt_check_json(extra: &str) -> serde_json::Value {
    let dir = tempfile::tempdir().unwrap();
    trident_json(
        dir.path(),
        &format!("rt-check --period-us 1000 --seconds 1.5 --json {extra}"),
    )
}

#[test]
fn rt_check_prints_its_timing_statistics_as_json() {
    let report = rt_check_json("");
    assert_eq!(report["period_us"], 1000);
    let cycles = report["cycles"].as_u64().unwrap();
    // A sanity range, not a timing assertion: a stalled machine may lose some cycles.
    assert!((500..=1600).contains(&cycles), "{cycles} cycles");
    assert!(report["overruns"].as_u64().is_some());
    let period = &report["period_error_us"];
    let [p50, p99, p999, max] = ["p50", "p99", "p999", "max"].map(|k| period[k].as_f64().unwrap());
    assert!(p50 <= p99 && p99 <= p999 && p999 <= max, "{period}");
    for k in ["p50", "p99", "max"] {
        assert!(report["compute_us"][k].as_f64().unwrap() > 0.0);
    }
    // The compute time split into the cycle's stages: each timed in every cycle, and together
    // within the cycle's compute time (the stages are nested in it, on the same clock).
    let stages = report["stages_us"].as_object().unwrap();
    let names = [
        "commands",
        "drive_read",
        "estimate",
        "supervise",
        "motion",
        "controller",
        "drive_write",
        "publish",
    ];
    assert_eq!(stages.len(), names.len(), "{stages:?}");
    let compute_count = report["compute_us"]["count"].as_u64().unwrap();
    let mut stage_mean_sum = 0.0;
    for name in names {
        let q = &stages[name];
        assert_eq!(q["count"].as_u64(), Some(compute_count), "{name}: {q}");
        stage_mean_sum += q["mean"].as_f64().unwrap();
    }
    let compute_mean = report["compute_us"]["mean"].as_f64().unwrap();
    assert!(
        stage_mean_sum > 0.0 && stage_mean_sum <= compute_mean + 0.01,
        "stages {stage_mean_sum} µs vs compute {compute_mean} µs on average"
    );
    assert!(report["realtime"]["fifo"]["status"].is_string());
}

/// The rings the loop publishes into are allocated zeroed, and the kernel maps such pages on
/// first touch: the loop took a page fault every few cycles until its first lap (165 in 5 s at
/// 2 ms), each in a cycle's publish. They are written once before the first cycle now — checked
/// without the memory lock, which would hide it where it is granted.
#[test]
fn regression_the_loop_takes_page_faults_in_its_cycles() {
    let report = rt_check_json("--no-lock-memory");
    let cycles = report["cycles"].as_u64().unwrap();
    let usage = &report["thread_usage"];
    let faults = usage["minor_faults"].as_u64().unwrap() + usage["major_faults"].as_u64().unwrap();
    assert!(
        faults * 50 < cycles,
        "{faults} page faults in {cycles} cycles: {usage}"
    );
    // The loop sleeps between cycles (a voluntary switch each, where it woke in time).
    assert!(usage["voluntary_switches"].as_u64().unwrap() > 0, "{usage}");
    // The plant's step is the simulated drive's work between cycles, timed apart from the
    // cycle's compute time.
    let between = &report["drive_between_cycles_us"];
    assert!(
        between["count"].as_u64().unwrap() >= cycles - 1,
        "{between}"
    );
    assert!(between["mean"].as_f64().unwrap() > 0.0, "{between}");
}

/// The CPUs each thread of process `pid` may run on, by thread name.
fn thread_cpus(pid: u32) -> Vec<(String, Vec<usize>)> {
    let mut threads = Vec::new();
    for task in std::fs::read_dir(format!("/proc/{pid}/task"))
        .unwrap()
        .flatten()
    {
        let path = task.path();
        let (Ok(name), Ok(status)) = (
            std::fs::read_to_string(path.join("comm")),
            std::fs::read_to_string(path.join("status")),
        ) else {
            continue;
        };
        let list = status
            .lines()
            .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
            .unwrap()
            .trim()
            .to_string();
        threads.push((name.trim().to_string(), parse_cpu_list(&list)));
    }
    threads
}

/// "0-2,5" → [0, 1, 2, 5].
fn parse_cpu_list(list: &str) -> Vec<usize> {
    list.split(',')
        .flat_map(|part| {
            let (a, b) = part.split_once('-').unwrap_or((part, part));
            a.parse::<usize>().unwrap()..=b.parse::<usize>().unwrap()
        })
        .collect()
}

/// By default the loop has a CPU to itself where there are two or more: it is pinned to the
/// last one the process may use, and every other thread of the server — HTTP, recorder, the
/// threads started after the loop — runs on the others. On one CPU nothing is pinned.
#[test]
fn serve_gives_the_loop_a_cpu_of_its_own() {
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(dir.path());
    // Threads the handlers start on demand, too.
    let (status, _) = server.http("GET", "/api/state", None, None);
    assert_eq!(status, 200);
    let mine = thread_cpus(std::process::id())
        .into_iter()
        .next()
        .unwrap()
        .1;
    let threads = thread_cpus(server.child.id());
    let (_, loop_cpus) = threads
        .iter()
        .find(|(name, _)| name == "trident-rt")
        .unwrap_or_else(|| panic!("no loop thread among {threads:?}"));
    if mine.len() < 2 {
        assert_eq!(loop_cpus, &mine, "one CPU: nothing pinned");
        return;
    }
    let loop_cpu = *mine.last().unwrap();
    assert_eq!(loop_cpus, &vec![loop_cpu], "{threads:?}");
    for (name, cpus) in &threads {
        if name != "trident-rt" {
            assert!(
                !cpus.contains(&loop_cpu),
                "{name} may run on the loop's CPU: {threads:?}"
            );
            assert!(!cpus.is_empty());
        }
    }
    assert!(
        server.banner.contains("other threads off its CPU granted"),
        "{}",
        server.banner
    );
}

/// The scheduling policy of process `pid`'s thread `name` (0 normal, 1 SCHED_FIFO).
fn thread_policy(pid: u32, name: &str) -> u32 {
    for task in std::fs::read_dir(format!("/proc/{pid}/task"))
        .unwrap()
        .flatten()
    {
        let path = task.path();
        if std::fs::read_to_string(path.join("comm")).is_ok_and(|c| c.trim() == name) {
            let sched = std::fs::read_to_string(path.join("sched")).unwrap();
            return sched
                .lines()
                .find_map(|l| l.strip_prefix("policy"))
                .and_then(|v| v.trim_start_matches([' ', ':']).trim().parse().ok())
                .unwrap_or_else(|| panic!("no policy in {sched}"));
        }
    }
    panic!("no thread {name} in process {pid}");
}

/// The loop asks for SCHED_FIFO (and locked memory) by default, and the banner says what it
/// got; `--no-realtime` keeps it in the normal scheduler.
#[test]
fn serve_asks_for_sched_fifo_by_default_and_no_realtime_opts_out() {
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(dir.path());
    let banner = &server.banner;
    let granted = banner.contains("SCHED_FIFO granted (priority 80)");
    assert!(
        granted || banner.contains("SCHED_FIFO refused ("),
        "not asked for: {banner}"
    );
    assert!(!banner.contains("memory lock not requested"), "{banner}");
    assert_eq!(
        thread_policy(server.child.id(), "trident-rt"),
        u32::from(granted)
    );
    drop(server);
    let plain = ServerProcess::start_with(
        dir.path(),
        &["--no-realtime"],
        std::process::Stdio::inherit(),
    );
    assert!(
        plain.banner.contains("SCHED_FIFO not requested")
            && plain.banner.contains("memory lock not requested"),
        "{}",
        plain.banner
    );
    assert_eq!(thread_policy(plain.child.id(), "trident-rt"), 0);
}

/// Progress: live lines on a terminal (a pseudo-terminal from `script`), nothing extra when
/// the output is piped.
#[test]
fn long_commands_show_progress_on_a_terminal_and_nothing_when_piped() {
    let dir = tempfile::tempdir().unwrap();
    let command = format!(
        "{} rt-check --seconds 1.5 --period-us 2000 --no-realtime --json",
        trident_tests::trident_bin().display()
    );
    let tty = std::process::Command::new("script")
        .args(["-qec", &command, "/dev/null"])
        .current_dir(dir.path())
        .output()
        .expect("script (util-linux) runs a command on a pseudo-terminal; install util-linux");
    let text = String::from_utf8_lossy(&tty.stdout);
    assert!(tty.status.success(), "{text}");
    assert!(
        text.contains("rt-check: ") && text.contains(" cycles, "),
        "{text}"
    );
    let piped = trident_line(
        dir.path(),
        "rt-check --seconds 1 --period-us 2000 --no-realtime --json",
    );
    assert_eq!(piped.code, 0, "{}", piped.stderr);
    assert!(!piped.stderr.contains("rt-check: "), "{}", piped.stderr);
    serde_json::from_str::<serde_json::Value>(&piped.stdout).expect("only the JSON report");
}

/// Issue 33: `trident tune`'s optimizer (the longest step) showed no progress of its own. On a
/// terminal the bar now says which evaluation of how many and the time left; piped, nothing.
#[test]
fn tune_shows_the_optimizers_evaluations_on_a_terminal() {
    let dir = tempfile::tempdir().unwrap();
    let args = "tune --plant paper --trajectory paper-line --max-evaluations 20 --threads 1";
    let command = format!(
        "{} {args} --out tty",
        trident_tests::trident_bin().display()
    );
    let tty = std::process::Command::new("script")
        .args(["-qec", &command, "/dev/null"])
        .current_dir(dir.path())
        .output()
        .expect("script (util-linux) runs a command on a pseudo-terminal; install util-linux");
    let text = String::from_utf8_lossy(&tty.stdout);
    assert!(tty.status.success(), "{text}");
    let shown: Vec<&str> = text
        .split(['\r', '\n'])
        .filter_map(|l| l.find("evaluation ").map(|at| &l[at..]))
        .collect();
    assert!(
        shown
            .iter()
            .any(|l| l.contains(" of 20, ETA ") && l.contains(" s")),
        "{text}"
    );
    assert!(text.contains("step optimizer"), "{text}");
    let piped = trident_line(dir.path(), &format!("{args} --out piped"));
    assert_eq!(piped.code, 0, "{}", piped.stderr);
    assert!(!piped.stderr.contains("evaluation"), "{}", piped.stderr);
}
