//! The segment against an independent EtherCAT master: SOEM (the open-source C master, through
//! its Python binding pysoem, installed by the test command into a venv named by
//! `TRIDENT_SOEM_PYTHON`). SOEM discovers the three drives, reads their EEPROMs and objects,
//! maps the process data from the PDO assignment it wrote by SDO, takes them to OP, and enables
//! each through the CiA 402 state machine by PDO with every working counter right. Needs root
//! (a namespace, a veth pair, raw sockets).

use std::process::Command;
use std::sync::atomic::Ordering;

use trident_ecat_sim::{Link, RunningSegment, SegmentConfig};

fn soem_python() -> String {
    let python = std::env::var("TRIDENT_SOEM_PYTHON").unwrap_or_else(|_| {
        panic!(
            "TRIDENT_SOEM_PYTHON is not set: it names a Python with pysoem (the test command, \
             scripts/test, installs pysoem==1.1.13 into a venv and sets it)"
        )
    });
    let ok = Command::new(&python)
        .args(["-c", "import pysoem"])
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ok,
        "{python} cannot import pysoem (pip install pysoem==1.1.13)"
    );
    python
}

#[test]
fn soem_configures_maps_and_enables_the_three_drives() {
    let python = soem_python();
    let link = Link::create().unwrap_or_else(|e| panic!("{e:#}"));
    let config = SegmentConfig::robot("paper").unwrap();
    let segment = RunningSegment::spawn(&link.segment, Some(link.netns_path()), &config)
        .unwrap_or_else(|e| panic!("{e:#}"));
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/soem/check_segment.py");
    let out = Command::new(&python)
        .arg(script)
        .arg(&link.master)
        .output()
        .expect("running the SOEM check");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "SOEM: {stderr}");
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let slaves = report["slaves"].as_array().unwrap();
    assert_eq!(slaves.len(), 3, "{report}");
    for (i, s) in slaves.iter().enumerate() {
        assert_eq!(s["vendor_id"], 0x0E51, "{s}");
        assert_eq!(s["product_code"], 0x0402, "{s}");
        assert_eq!(s["serial"], i + 1, "{s}");
        assert_eq!(s["device_type"], 0x0002_0192, "{s}");
        assert_ne!(
            s["modes"].as_u64().unwrap() & (1 << 9),
            0,
            "CST among the modes: {s}"
        );
    }
    // 3 × (5 output + 15 input bytes); an LRW counts 3 per drive that reads and writes.
    assert_eq!(report["io_bytes"], 60, "{report}");
    assert_eq!(report["expected_wkc"], 9, "{report}");
    assert_eq!(report["bad_wkc"], 0, "{report}");
    assert!(report["enabled_cycles"].as_u64().unwrap() >= 20, "{report}");
    assert!(segment.stats.process_data_frames.load(Ordering::Acquire) >= 100);
}
