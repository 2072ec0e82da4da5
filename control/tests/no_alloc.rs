//! The per-cycle calls allocate nothing: a counting global allocator watches 10 000 cycles of
//! controller update, trajectory sample, model evaluation and plant step (through `ClosedLoop`,
//! which also runs the estimator).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use nalgebra::{Vector2, Vector3};
use trident_control::controller::ControllerKind;
use trident_control::experiment::{ClosedLoop, ExperimentConfig, RunSample};
use trident_control::trajectory::{CirclePath, LinePath, MotionLimits, Trajectory, WaypointPath};
use trident_control::{
    ControlInput, ControlOutput, Controller, ControllerConfig, ControllerGains, Evaluation,
    MeasuredState, Plant, PlantConfig, RobotDescription, RobotModel,
};

struct Counting;

thread_local! {
    // Per thread, so tests running in parallel do not see each other's allocations.
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

#[allow(unsafe_code)]
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> u64 {
    ALLOCATIONS.with(|c| c.get())
}

#[test]
fn closed_loop_cycles_do_not_allocate() {
    let robot = RobotDescription::default_robot();
    let trajectories = [
        Trajectory::Line(LinePath::paper()),
        Trajectory::Circle(CirclePath::paper()),
        Trajectory::Waypoints(
            WaypointPath::new(
                &[
                    Vector2::new(0.26, 0.22),
                    Vector2::new(0.32, 0.22),
                    Vector2::new(0.30, 0.28),
                ],
                &MotionLimits::PAPER,
            )
            .unwrap(),
        ),
        // The identification's excitation, a rest-to-rest Fourier series.
        trident_control::inertial::excitation::excitation_trajectory(
            &trident_control::RobotModel::new(&robot),
            &trident_control::inertial::excitation::ExcitationConfig {
                evaluations: 50,
                periods: 1,
                ..Default::default()
            },
        )
        .unwrap(),
    ];
    for kind in ControllerKind::ALL {
        for (t, trajectory) in trajectories.iter().enumerate() {
            let mut lp = ClosedLoop::new(
                &robot,
                &PlantConfig::preset("paper").unwrap(),
                ControllerConfig::new(ControllerGains::default_for(kind)),
                trajectory.clone(),
                &ExperimentConfig::default(),
            )
            .unwrap();
            let mut sample = RunSample::default();
            lp.cycle(&mut sample).unwrap(); // warm-up
            let before = allocations();
            let cycles = if t == 0 { 10_000 } else { 500 };
            for _ in 0..cycles {
                lp.cycle(&mut sample).unwrap();
            }
            assert_eq!(
                allocations() - before,
                0,
                "{kind:?} on trajectory {t} allocated"
            );
        }
    }
}

#[test]
fn controller_model_trajectory_and_plant_calls_do_not_allocate() {
    let robot = RobotDescription::default_robot();
    let model = RobotModel::new(&robot);
    let mut controller =
        Controller::new(&model, ControllerConfig::new(ControllerGains::NCT_PAPER_1)).unwrap();
    let trajectory = Trajectory::Circle(CirclePath::paper());
    let mut plant = Plant::new(
        &robot,
        &PlantConfig::preset("paper").unwrap(),
        0.002,
        trajectory.start_m(),
    )
    .unwrap();
    let mut eval = Evaluation::default();
    let mut out = ControlOutput::default();
    let before = allocations();
    for k in 0..10_000 {
        let t = k as f64 * 1e-4;
        let reference = trajectory.sample(t);
        model
            .dynamics
            .evaluate(&reference.position_m, &reference.velocity_m_s, &mut eval)
            .unwrap();
        let input = ControlInput {
            reference,
            measured: MeasuredState {
                position_m: reference.position_m,
                velocity_m_s: reference.velocity_m_s,
            },
        };
        let _ = controller.update(&input, &mut out);
        if k % 20 == 0 {
            plant.step(&Vector3::zeros()).unwrap();
            let _ = plant.read().unwrap();
        }
    }
    assert_eq!(allocations() - before, 0);
}
