//! The controller in use, and the one it replaced while torque blends from the old to the new
//! (the bumpless transfer).

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use trident_control::{ControlInput, ControlOutput, Controller, ControllerKind, Status};

use super::command::{Garbage, Retirer};

fn smoothstep(u: f64) -> f64 {
    let u = u.clamp(0.0, 1.0);
    u * u * (3.0 - 2.0 * u)
}

/// What one update gave.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct SlotOutput {
    /// The torque to apply (blended during a transfer) [N·m].
    pub torque_nm: Vector3<f64>,
    /// The active controller's status.
    pub status: Status,
    /// A transfer from the previous controller is under way.
    pub transferring: bool,
}

/// The active controller, its version, and the transfer from the previous one.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct ControllerSlot {
    active: Box<Controller>,
    previous: Option<Box<Controller>>,
    transfer_elapsed_s: f64,
    transfer_s: f64,
    version: u64,
    torque_limit_nm: f64,
    output: ControlOutput,
    transfer_output: ControlOutput,
}

impl ControllerSlot {
    /// `controller` as version 1, clamped at `torque_limit_nm`; replacements blend over
    /// `transfer_s` (0: switch at once).
    pub fn new(mut controller: Box<Controller>, torque_limit_nm: f64, transfer_s: f64) -> Self {
        controller.set_torque_limit(torque_limit_nm);
        Self {
            active: controller,
            previous: None,
            transfer_elapsed_s: 0.0,
            transfer_s,
            version: 1,
            torque_limit_nm,
            output: ControlOutput::default(),
            transfer_output: ControlOutput::default(),
        }
    }

    /// The active law.
    pub fn kind(&self) -> ControllerKind {
        self.active.kind()
    }

    /// The gains version the samples carry.
    pub fn version(&self) -> u64 {
        self.version
    }

    /// The active controller's last output.
    pub fn output(&self) -> &ControlOutput {
        &self.output
    }

    /// The active controller.
    pub fn active(&self) -> &Controller {
        &self.active
    }

    /// Put `controller` in place of the active one off the loop thread (a what-if's gains
    /// from its first cycle): same version, no transfer.
    pub fn install(&mut self, mut controller: Box<Controller>) {
        controller.set_torque_limit(self.torque_limit_nm);
        self.active = controller;
        self.previous = None;
    }

    /// Replace the active controller; with torque on (and a transfer time), the old one keeps
    /// contributing while the torque blends over. Returns the new version.
    pub fn replace(&mut self, mut new: Box<Controller>, torque_on: bool, out: &Retirer) -> u64 {
        new.set_torque_limit(self.torque_limit_nm);
        let old = std::mem::replace(&mut self.active, new);
        if self.transfer_s > 0.0 && torque_on {
            if let Some(oldest) = self.previous.replace(old) {
                out.retire(Garbage::Controller(oldest));
            }
            self.transfer_elapsed_s = 0.0;
        } else {
            out.retire(Garbage::Controller(old));
        }
        self.version += 1;
        self.version
    }

    /// Torque for `input`, blended from the previous controller during a transfer.
    pub fn update(&mut self, input: &ControlInput, dt_s: f64, out: &Retirer) -> SlotOutput {
        let status = self.active.update(input, &mut self.output);
        let mut torque_nm = self.output.torque_nm;
        let mut transferring = false;
        if let Some(previous) = &mut self.previous {
            previous.update(input, &mut self.transfer_output);
            let w = smoothstep(self.transfer_elapsed_s / self.transfer_s);
            torque_nm = self.transfer_output.torque_nm * (1.0 - w) + torque_nm * w;
            transferring = true;
            self.transfer_elapsed_s += dt_s;
            if self.transfer_elapsed_s >= self.transfer_s
                && let Some(p) = self.previous.take()
            {
                out.retire(Garbage::Controller(p));
            }
        }
        SlotOutput {
            torque_nm,
            status,
            transferring,
        }
    }

    /// Torque off: the output only reports the errors, and a transfer in progress ends.
    pub fn idle(&mut self, input: &ControlInput, out: &Retirer) {
        self.output = ControlOutput {
            error_m: input.reference.position_m - input.measured.position_m,
            error_rate_m_s: input.reference.velocity_m_s - input.measured.velocity_m_s,
            ..ControlOutput::default()
        };
        if let Some(p) = self.previous.take() {
            out.retire(Garbage::Controller(p));
        }
    }
}
