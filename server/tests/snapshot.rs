//! Snapshots against golden images (per-pixel difference statistics, not exact bytes), on the
//! GPU or the software Vulkan driver. A machine with no adapter fails here with the fix.
//!
//! `TRIDENT_UPDATE_GOLDEN=1 cargo test -p trident --test snapshot` rewrites the golden images.

use std::path::PathBuf;

use trident::render::{Renderer, Scene, TrailPoint, decode_png};
use trident::run_row::{RunRow, read_rows};
use trident_control::trajectory::{CirclePath, Trajectory};
use trident_control::{ControllerGains, RobotDescription, RobotModel};
use trident_runtime::{Command, Mode, ReadOutcome, Sample, SimRig};

fn renderer() -> Renderer {
    Renderer::new().unwrap_or_else(|e| {
        panic!("{e}\n(the test command installs Debian's mesa-vulkan-drivers for the software renderer)")
    })
}

fn outline(robot: &RobotDescription) -> Vec<[f64; 2]> {
    RobotModel::new(robot).workspace_outline()
}

/// A fixed robot state: the paper's circle as the path, a trail with a known error pattern.
fn fixed_scene() -> Scene {
    let robot = RobotDescription::default_robot();
    let circle = CirclePath::paper();
    let d = circle.duration_s();
    let mut scene = Scene::at_rest(&robot, outline(&robot), [0.32, 0.27]);
    scene.path_m = (0..=300)
        .map(|k| {
            let p = circle.sample(d * k as f64 / 300.0).position_m;
            [p.x, p.y]
        })
        .collect();
    scene.trail = (0..200)
        .map(|k| {
            let p = circle.sample(d * 0.6 * k as f64 / 200.0).position_m;
            TrailPoint {
                position_m: [p.x, p.y],
                error_m: 3e-4 * (k as f64 / 20.0).sin().abs(),
            }
        })
        .collect();
    scene.reference_m = Some([0.3202, 0.2701]);
    scene.error_m = [2e-4, 1e-4];
    scene.auto_error_scale();
    scene
}

/// The paper's circle run through the real runtime on a virtual clock, as a run's CSV.
fn recorded_run_csv() -> String {
    let mut rig = SimRig::paper(ControllerGains::NCT_PAPER_1);
    let mut reader = rig.handle.subscribe();
    rig.command(Command::Enable).unwrap();
    rig.stepper.run(5);
    rig.load(Trajectory::Circle(CirclePath::paper()), true)
        .unwrap();
    rig.handle.send(Command::Start).unwrap();
    let mut text = RunRow::header_line();
    let mut s = Sample::default();
    let mut started = false;
    for _ in 0..2000 {
        rig.stepper.run(1);
        while reader.next(&mut s) == ReadOutcome::Record {
            started |= s.mode == Mode::Running;
            if started {
                RunRow::from_sample(&s).append_to(&mut text).unwrap();
            }
        }
        if started && rig.stepper.mode() == Mode::Enabled {
            break;
        }
    }
    text
}

fn golden(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../assets/golden")
        .join(name)
}

/// Compare with the golden image: same size, mean channel difference under 1/255, and under
/// 0.3 % of pixels off by more than 48/255 (drivers antialias edges a little differently).
fn assert_matches_golden(png: &[u8], name: &str) {
    let path = golden(name);
    if std::env::var_os("TRIDENT_UPDATE_GOLDEN").is_some() {
        std::fs::write(&path, png).unwrap();
        return;
    }
    let expected = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let (w0, h0, a) = decode_png(&expected).unwrap();
    let (w1, h1, b) = decode_png(png).unwrap();
    assert_eq!((w1, h1), (w0, h0), "{name}: size");
    let mut total = 0u64;
    let mut off = 0usize;
    for (pa, pb) in a.chunks(4).zip(b.chunks(4)) {
        let d = pa
            .iter()
            .zip(pb)
            .map(|(x, y)| (*x as i32 - *y as i32).unsigned_abs())
            .max()
            .unwrap_or(0);
        total += pa
            .iter()
            .zip(pb)
            .map(|(x, y)| (*x as i32 - *y as i32).unsigned_abs() as u64)
            .sum::<u64>();
        if d > 48 {
            off += 1;
        }
    }
    let pixels = (w0 * h0) as usize;
    let mean = total as f64 / (pixels * 4) as f64;
    let fraction = off as f64 / pixels as f64;
    if mean >= 1.0 || fraction >= 0.003 {
        let actual = std::env::temp_dir().join(format!("actual-{name}"));
        std::fs::write(&actual, png).unwrap();
        panic!(
            "{name}: mean difference {mean:.3}/255, {:.3} % pixels off; the render is at {}",
            fraction * 100.0,
            actual.display()
        );
    }
}

#[test]
fn a_fixed_robot_state_matches_its_golden_image() {
    let png = renderer().render_png(&fixed_scene(), 800, 800).unwrap();
    assert_matches_golden(&png, "fixed-state.png");
}

#[test]
fn a_recorded_run_matches_its_golden_image() {
    let robot = RobotDescription::default_robot();
    let rows = read_rows(recorded_run_csv().as_bytes()).unwrap();
    let scene = Scene::from_run(&robot, outline(&robot), &rows).unwrap();
    assert!(
        scene.trail.len() > 300,
        "{} trail points",
        scene.trail.len()
    );
    let png = renderer().render_png(&scene, 800, 800).unwrap();
    assert_matches_golden(&png, "run-paper-circle.png");
}

#[test]
fn an_image_has_the_requested_size_and_is_not_blank() {
    let r = renderer();
    for (w, h) in [(640, 360), (123, 457), (1, 1)] {
        let png = r.render_png(&fixed_scene(), w, h).unwrap();
        let (width, height, pixels) = decode_png(&png).unwrap();
        assert_eq!((width, height), (w, h));
        if w > 100 {
            let non_white = pixels
                .chunks(4)
                .filter(|p| p[0] < 250 || p[1] < 250 || p[2] < 250)
                .count();
            assert!(
                non_white as f64 > 0.05 * (w * h) as f64,
                "{w}×{h}: {non_white} drawn pixels"
            );
            let mut colours: Vec<&[u8]> = pixels.chunks(4).collect();
            colours.sort();
            colours.dedup();
            assert!(colours.len() > 50, "antialiased: {} colours", colours.len());
        }
    }
    assert!(r.render_png(&fixed_scene(), 0, 10).is_err());
    assert!(r.render_png(&fixed_scene(), 4097, 10).is_err());
    let big = r.render_png(&fixed_scene(), 4096, 4096).unwrap();
    assert_eq!(decode_png(&big).unwrap().0, 4096);
}

/// Issue 16: snapshots carried no text — no "5 cm", no numbers on the error colour bar, no run
/// or time. Drawn from the glyph atlas now: ink where each label goes, and the caption appears
/// exactly where the scene has one.
#[test]
fn regression_snapshots_carried_no_text() {
    let robot = RobotDescription::default_robot();
    let rows = read_rows(recorded_run_csv().as_bytes()).unwrap();
    let mut scene = Scene::from_run(&robot, outline(&robot), &rows).unwrap();
    let r = renderer();
    let (w, h) = (800u32, 800u32);
    let dark_in = |pixels: &[u8], x0: u32, y0: u32, x1: u32, y1: u32| {
        (y0..y1)
            .flat_map(|y| (x0..x1).map(move |x| (x, y)))
            .filter(|&(x, y)| {
                let p = &pixels[((y * w + x) * 4) as usize..][..3];
                p.iter().all(|&c| c < 150)
            })
            .count()
    };
    scene.caption = Some("run-test · t = 1.59 s".into());
    let (_, _, with) = decode_png(&r.render_png(&scene, w, h).unwrap()).unwrap();
    scene.caption = None;
    let (_, _, without) = decode_png(&r.render_png(&scene, w, h).unwrap()).unwrap();
    // The caption, at the top right.
    assert!(dark_in(&with, 560, 10, 790, 34) > 40, "no caption");
    assert_eq!(
        dark_in(&without, 560, 10, 790, 34),
        0,
        "ink without a caption"
    );
    // "5 cm" above the scale bar (x 20–60, baseline 34 px above the bottom).
    assert!(dark_in(&without, 18, 752, 62, 768) > 20, "no \"5 cm\"");
    // The colour bar's numbers, under its ticks (the bar spans x 300–500).
    assert!(
        dark_in(&without, 290, 776, 510, 790) > 40,
        "no legend numbers"
    );
}
