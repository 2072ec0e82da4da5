//! The drive the loop runs: the simulated robot on a plant, or CiA 402 axes on EtherCAT.

use std::sync::Arc;

use trident_control::{PlantConfig, RobotDescription};
use trident_ethercat::{DriveConfig, DriveKind, EthercatDrive};
use trident_runtime::{
    Drive, FaultInjector, RingReader, RuntimeConfig, SimDrive, SimDriveConfig, SimStateRecord,
};

use super::StationError;

/// A drive for the loop; where it is the simulated robot, its fault injector and (when asked)
/// the reader of its state before every cycle.
pub struct OpenedDrive {
    /// The drive.
    pub drive: Box<dyn Drive>,
    /// The simulated robot's fault injector.
    pub faults: Option<Arc<FaultInjector>>,
    /// The simulated robot's states (for the replay record's what-if).
    pub sim_states: Option<RingReader<SimStateRecord>>,
}

/// The drive of `config`: the simulated robot on `plant`, or the EtherCAT bus; for the
/// simulated one also its fault injector, and with `states` (a ring capacity) its states.
pub fn open_drive(
    config: &DriveConfig,
    robot: &RobotDescription,
    plant: &PlantConfig,
    runtime: &RuntimeConfig,
    states: Option<usize>,
) -> Result<OpenedDrive, StationError> {
    config.validate().map_err(StationError::config)?;
    config
        .validate_for_period(runtime.period_s)
        .map_err(StationError::config)?;
    match config.kind {
        DriveKind::Sim => {
            let mut drive = SimDrive::new(robot, plant, runtime.period_s)
                .map_err(StationError::config)?
                .with_config(SimDriveConfig {
                    watchdog_periods: config.sim_watchdog_periods,
                });
            let sim_states = states.map(|capacity| drive.publish_states(capacity));
            let faults = drive.faults();
            Ok(OpenedDrive {
                drive: Box::new(drive),
                faults: Some(faults),
                sim_states,
            })
        }
        DriveKind::Ethercat => {
            let limit = runtime
                .limits
                .torque_limit_nm
                .unwrap_or(robot.limits.torque_nm)
                .min(robot.limits.torque_nm);
            Ok(OpenedDrive {
                drive: Box::new(
                    EthercatDrive::new(config.clone(), runtime.period_s, limit)
                        .with_realtime(runtime.realtime),
                ),
                faults: None,
                sim_states: None,
            })
        }
    }
}
