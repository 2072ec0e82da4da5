//! Seeded random trajectories and states never produce a non-finite torque.

use nalgebra::Vector2;
use trident_control::controller::ControllerKind;
use trident_control::experiment::{self, ExperimentConfig};
use trident_control::rng::SplitMix64;
use trident_control::trajectory::{
    self, CirclePath, CircleStart, Direction, LinePath, MotionLimits, PathLimits, Trajectory,
};
use trident_control::{
    ControlInput, ControlOutput, Controller, ControllerConfig, ControllerGains, MeasuredState,
    PlantConfig, RobotDescription, RobotModel, Status,
};

fn random_point(rng: &mut SplitMix64, model: &RobotModel) -> Vector2<f64> {
    loop {
        let p = Vector2::new(rng.range(0.1, 0.45), rng.range(0.05, 0.45));
        if model.mechanism().contains_with_margins(&p, &model.margins) {
            return p;
        }
    }
}

fn random_trajectory(rng: &mut SplitMix64, model: &RobotModel) -> Trajectory {
    let limits = MotionLimits {
        max_velocity: rng.range(0.05, 1.5),
        max_acceleration: rng.range(1.0, 40.0),
        max_jerk: rng.range(50.0, 2000.0),
    };
    if rng.uniform() < 0.5 {
        Trajectory::Line(
            LinePath::new(random_point(rng, model), random_point(rng, model), &limits).unwrap(),
        )
    } else {
        let center = random_point(rng, model);
        let start = center + 0.01 * Vector2::new(rng.range(-6.0, 6.0), rng.range(-6.0, 6.0));
        let direction = if rng.uniform() < 0.5 {
            Direction::Ccw
        } else {
            Direction::Cw
        };
        let ramp = if rng.uniform() < 0.8 {
            CircleStart::Ramp {
                max_acceleration: limits.max_acceleration,
                max_jerk: limits.max_jerk,
            }
        } else {
            CircleStart::Step
        };
        Trajectory::Circle(
            CirclePath::new(
                center,
                start,
                limits.max_velocity,
                rng.range(0.1, 2.0),
                direction,
                ramp,
            )
            .unwrap(),
        )
    }
}

#[test]
fn thousands_of_random_trajectories_never_give_a_non_finite_torque() {
    let robot = RobotDescription::default_robot();
    let model = RobotModel::new(&robot);
    let limits = PathLimits {
        max_acceleration_m_s2: 1e3,
        max_speed_m_s: 10.0,
        ..PathLimits::with_margins(model.margins)
    };
    let mut controllers: Vec<Controller> = ControllerKind::ALL
        .iter()
        .map(|k| {
            Controller::new(
                &model,
                ControllerConfig::new(ControllerGains::default_for(*k)),
            )
            .unwrap()
        })
        .collect();
    let mut rng = SplitMix64::new(2009);
    let mut out = ControlOutput::default();
    let (mut accepted, mut updates) = (0, 0);
    while accepted < 3000 {
        let trajectory = random_trajectory(&mut rng, &model);
        if trajectory::validate(&trajectory, model.mechanism(), &limits, None).is_err() {
            continue;
        }
        accepted += 1;
        for k in 0..=20 {
            let reference = trajectory.sample(trajectory.duration_s() * k as f64 / 20.0);
            let measured = MeasuredState {
                position_m: reference.position_m
                    + 0.003 * Vector2::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)),
                velocity_m_s: reference.velocity_m_s
                    + 0.3 * Vector2::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)),
            };
            for c in controllers.iter_mut() {
                let status = c.update(
                    &ControlInput {
                        reference,
                        measured,
                    },
                    &mut out,
                );
                assert!(
                    out.torque_nm.iter().all(|t| t.is_finite()),
                    "{:?}: {status:?}",
                    c.kind()
                );
                assert!(out.lyapunov.is_finite());
                // Near the workspace boundary a perturbed state can leave it: that is a fault
                // with zero torque, never a NaN.
                if let Status::Fault(_) = status {
                    assert_eq!(out.torque_nm, nalgebra::Vector3::zeros());
                }
                updates += 1;
            }
        }
    }
    assert!(updates > 300_000);
}

#[test]
fn non_finite_inputs_are_reported_not_propagated() {
    let model = RobotModel::new(&RobotDescription::default_robot());
    let mut c =
        Controller::new(&model, ControllerConfig::new(ControllerGains::NCT_PAPER_1)).unwrap();
    let mut out = ControlOutput::default();
    let mut input = ControlInput::default();
    input.reference.position_m = Vector2::new(0.29, f64::NAN);
    input.measured.position_m = Vector2::new(0.29, 0.25);
    assert!(matches!(c.update(&input, &mut out), Status::Fault(_)));
    assert_eq!(out.torque_nm, nalgebra::Vector3::zeros());
}

#[test]
fn random_closed_loop_runs_on_the_paper_plant_stay_finite() {
    let robot = RobotDescription::default_robot();
    let model = RobotModel::new(&robot);
    let limits = PathLimits::with_margins(model.margins);
    let plant = PlantConfig::preset("paper").unwrap();
    let mut rng = SplitMix64::new(7);
    let mut runs = 0;
    while runs < 60 {
        let trajectory = random_trajectory(&mut rng, &model);
        if trajectory.duration_s() > 1.5
            || trajectory::validate(&trajectory, model.mechanism(), &limits, None).is_err()
        {
            continue;
        }
        let kind = ControllerKind::ALL[runs % 5];
        let run = experiment::run(
            &robot,
            &plant,
            ControllerConfig::new(ControllerGains::default_for(kind)),
            &trajectory,
            &ExperimentConfig::default(),
        )
        .unwrap_or_else(|e| panic!("{kind:?} on {trajectory:?}: {e}"));
        assert!(
            run.samples
                .iter()
                .all(|s| s.torque_nm.iter().all(|t| t.is_finite()))
        );
        runs += 1;
    }
}
