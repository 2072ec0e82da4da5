//! One 800×800 snapshot rendered and PNG-encoded with the device warm (the software Vulkan
//! driver on a machine without a GPU).

use criterion::{Criterion, criterion_group, criterion_main};
use trident::render::{Renderer, Scene, TrailPoint};
use trident_control::trajectory::CirclePath;
use trident_control::{RobotDescription, RobotModel};

fn scene() -> Scene {
    let robot = RobotDescription::default_robot();
    let m = RobotModel::new(&robot);
    let outline = m.workspace_outline();
    let circle = CirclePath::paper();
    let d = circle.duration_s();
    let mut scene = Scene::at_rest(&robot, outline, [0.29, 0.31]);
    scene.path_m = (0..=400)
        .map(|k| {
            let p = circle.sample(d * k as f64 / 400.0).position_m;
            [p.x, p.y]
        })
        .collect();
    // A whole run's trail: every second cycle of the paper's circle.
    scene.trail = (0..207)
        .map(|k| {
            let p = circle.sample(d * k as f64 / 207.0).position_m;
            TrailPoint {
                position_m: [p.x, p.y],
                error_m: 2e-4 * (k as f64 / 15.0).sin().abs(),
            }
        })
        .collect();
    scene.auto_error_scale();
    scene
}

fn bench(c: &mut Criterion) {
    let renderer = Renderer::new().expect("a graphics adapter (install mesa-vulkan-drivers)");
    let scene = scene();
    // Warm: the first frame compiles the shaders.
    renderer.render_png(&scene, 800, 800).unwrap();
    let mut group = c.benchmark_group("snapshot");
    group.sample_size(50);
    group.bench_function("render_encode_800", |b| {
        b.iter(|| renderer.render_png(&scene, 800, 800).unwrap())
    });
    group.bench_function("render_only_800", |b| {
        b.iter(|| renderer.render_rgba(&scene, 800, 800).unwrap())
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
