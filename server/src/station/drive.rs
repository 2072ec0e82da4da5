//! The drive the loop runs: the simulated robot on a plant, or CiA 402 axes on EtherCAT.

use std::sync::Arc;

use trident_control::{PlantConfig, RobotDescription};
use trident_ethercat::{DriveConfig, DriveKind, EthercatDrive};
use trident_runtime::{Drive, FaultInjector, RuntimeConfig, SimDrive, SimDriveConfig};

use super::StationError;

/// A drive for the loop, and the simulated robot's fault injector where it is one.
pub type OpenedDrive = (Box<dyn Drive>, Option<Arc<FaultInjector>>);

/// The drive of `config`: the simulated robot on `plant`, or the EtherCAT bus; for the
/// simulated one also its fault injector.
pub fn open_drive(
    config: &DriveConfig,
    robot: &RobotDescription,
    plant: &PlantConfig,
    runtime: &RuntimeConfig,
) -> Result<OpenedDrive, StationError> {
    config.validate().map_err(StationError::config)?;
    config
        .validate_for_period(runtime.period_s)
        .map_err(StationError::config)?;
    match config.kind {
        DriveKind::Sim => {
            let drive = SimDrive::new(robot, plant, runtime.period_s)
                .map_err(StationError::config)?
                .with_config(SimDriveConfig {
                    watchdog_periods: config.sim_watchdog_periods,
                });
            let faults = drive.faults();
            Ok((Box::new(drive), Some(faults)))
        }
        DriveKind::Ethercat => {
            let limit = runtime
                .limits
                .torque_limit_nm
                .unwrap_or(robot.limits.torque_nm)
                .min(robot.limits.torque_nm);
            Ok((
                Box::new(
                    EthercatDrive::new(config.clone(), runtime.period_s, limit)
                        .with_realtime(runtime.realtime),
                ),
                None,
            ))
        }
    }
}
