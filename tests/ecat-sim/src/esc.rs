//! One EtherCAT slave controller (ESC, ETG.1000.4): its register and process-RAM memory and the
//! behaviour behind registers — AL control and status, the SII EEPROM interface, sync managers
//! (mailbox and buffered), FMMUs, distributed clocks and the process-data watchdog — with the
//! servo drive as its application.

use crate::servo::Servo;
use crate::sii::{self, layout};
use crate::{coe, servo};

/// Bytes of registers and process RAM.
pub const MEMORY_SIZE: usize = 0x2000;

/// Register addresses (ETG.1000.4 Table 31 ff.).
pub mod reg {
    /// Type.
    pub const TYPE: u16 = 0x0000;
    /// ESC features supported.
    pub const FEATURES: u16 = 0x0008;
    /// Configured station address.
    pub const STATION_ADDRESS: u16 = 0x0010;
    /// DL status.
    pub const DL_STATUS: u16 = 0x0110;
    /// AL control.
    pub const AL_CONTROL: u16 = 0x0120;
    /// AL status.
    pub const AL_STATUS: u16 = 0x0130;
    /// AL status code.
    pub const AL_STATUS_CODE: u16 = 0x0134;
    /// Watchdog divider.
    pub const WATCHDOG_DIVIDER: u16 = 0x0400;
    /// Watchdog time, process data.
    pub const WATCHDOG_TIME_PD: u16 = 0x0420;
    /// SII control/status.
    pub const SII_CONTROL: u16 = 0x0502;
    /// SII address.
    pub const SII_ADDRESS: u16 = 0x0504;
    /// SII data.
    pub const SII_DATA: u16 = 0x0508;
    /// FMMU 0.
    pub const FMMU0: u16 = 0x0600;
    /// Sync manager 0.
    pub const SM0: u16 = 0x0800;
    /// DC receive time, port 0.
    pub const DC_TIME_PORT0: u16 = 0x0900;
    /// DC system time.
    pub const DC_SYSTEM_TIME: u16 = 0x0910;
    /// DC local receive time of port 0 (64 bit).
    pub const DC_RECEIVE_TIME: u16 = 0x0918;
    /// DC system time offset.
    pub const DC_SYSTEM_TIME_OFFSET: u16 = 0x0920;
    /// DC sync activation.
    pub const DC_SYNC_ACTIVE: u16 = 0x0981;
    /// DC start time of the cyclic operation (SYNC0's first pulse, system time, 64 bit).
    pub const DC_SYNC_START_TIME: u16 = 0x0990;
    /// DC SYNC0 cycle time.
    pub const DC_SYNC0_CYCLE: u16 = 0x09A0;
}

/// AL status codes (ETG.1000.6 Table 11) the ESC reports.
pub mod al_code {
    /// Invalid requested state change.
    pub const INVALID_STATE_CHANGE: u16 = 0x0011;
    /// Bootstrap not supported.
    pub const NO_BOOTSTRAP: u16 = 0x0013;
    /// Invalid mailbox configuration (PRE-OP).
    pub const INVALID_MAILBOX: u16 = 0x0016;
    /// Sync manager watchdog.
    pub const SM_WATCHDOG: u16 = 0x001B;
    /// Invalid output configuration.
    pub const INVALID_OUTPUTS: u16 = 0x001D;
    /// Invalid input configuration.
    pub const INVALID_INPUTS: u16 = 0x001E;
    /// Invalid DC SYNC configuration.
    pub const INVALID_DC_SYNC: u16 = 0x0030;
}

/// AL states.
pub mod al_state {
    /// INIT.
    pub const INIT: u8 = 1;
    /// PRE-OP.
    pub const PRE_OP: u8 = 2;
    /// BOOT.
    pub const BOOT: u8 = 3;
    /// SAFE-OP.
    pub const SAFE_OP: u8 = 4;
    /// OP.
    pub const OP: u8 = 8;
}

/// Propagation delay through one ESC on the forward path [ns].
pub const FORWARD_DELAY_NS: u64 = 280;

/// One slave controller with its drive.
pub struct Esc {
    mem: Vec<u8>,
    eeprom: Vec<u8>,
    /// The application.
    pub servo: Servo,
    /// Position on the bus (0 first).
    pub position: usize,
    /// Slaves after this one on the bus.
    pub downstream: usize,
    state: u8,
    error: bool,
    code: u16,
    mailbox_response_full: bool,
    local_base_ns: u64,
    /// How much faster this ESC's clock runs than the segment's [ppm].
    drift_ppm: f64,
    last_outputs_ns: u64,
    /// Outputs arrived in the frame being processed.
    pub outputs_arrived: bool,
    /// A state this ESC refuses to enter, with the AL status code it gives (fault injection).
    pub refused_state: Option<(u8, u16)>,
}

fn covers(start: u16, len: usize, reg: u16, reg_len: usize) -> bool {
    let (s, e) = (start as usize, start as usize + len);
    let (rs, re) = (reg as usize, reg as usize + reg_len);
    s < re && rs < e
}

impl Esc {
    /// The ESC at bus `position` with `downstream` slaves after it, running `servo`.
    pub fn new(servo: Servo, position: usize, downstream: usize) -> Self {
        let eeprom = sii::image(&servo.config.identity, &servo.config.name);
        let mut esc = Self {
            mem: vec![0; MEMORY_SIZE],
            eeprom,
            servo,
            position,
            downstream,
            state: al_state::INIT,
            error: false,
            code: 0,
            mailbox_response_full: false,
            // Every ESC's local clock started at its own power-on.
            local_base_ns: 1_000_000_007 * (position as u64 + 1),
            drift_ppm: 0.0,
            last_outputs_ns: 0,
            outputs_arrived: false,
            refused_state: None,
        };
        esc.mem[reg::TYPE as usize] = 0x11; // "ET1100"-like
        esc.mem[0x0004] = 8; // FMMUs
        esc.mem[0x0005] = 8; // sync managers
        esc.mem[0x0006] = 8; // process RAM [KiB]
        let features: u16 = if esc.servo.config.distributed_clocks {
            0x010C // DC, 64-bit DC, enhanced DC sync activation
        } else {
            0
        };
        esc.put16(reg::FEATURES, features);
        // Ports 0 and 1 open with links where there is a neighbour, the others closed.
        let dl: u16 = if downstream > 0 { 0x5A30 } else { 0x5610 };
        esc.put16(reg::DL_STATUS, dl);
        esc.put16(reg::WATCHDOG_DIVIDER, 2498);
        esc.put16(reg::WATCHDOG_TIME_PD, 1000);
        esc.put16(reg::SII_CONTROL, 0x0040);
        esc.refresh_al_status();
        esc
    }

    fn put16(&mut self, at: u16, v: u16) {
        self.mem[at as usize..at as usize + 2].copy_from_slice(&v.to_le_bytes());
    }
    fn get16(&self, at: u16) -> u16 {
        u16::from_le_bytes([self.mem[at as usize], self.mem[at as usize + 1]])
    }
    fn get32(&self, at: u16) -> u32 {
        u32::from_le_bytes(self.mem[at as usize..at as usize + 4].try_into().unwrap())
    }
    fn get64(&self, at: u16) -> u64 {
        u64::from_le_bytes(self.mem[at as usize..at as usize + 8].try_into().unwrap())
    }
    fn put64(&mut self, at: u16, v: u64) {
        self.mem[at as usize..at as usize + 8].copy_from_slice(&v.to_le_bytes());
    }

    /// The configured station address.
    pub fn station_address(&self) -> u16 {
        self.get16(reg::STATION_ADDRESS)
    }

    /// The AL state (1, 2, 4, 8).
    pub fn al_state(&self) -> u8 {
        self.state
    }

    fn local_ns(&self, now_ns: u64) -> u64 {
        let drift = (now_ns as f64 * self.drift_ppm * 1e-6) as i64;
        now_ns.saturating_add_signed(drift) + self.local_base_ns
    }

    /// This ESC's clock runs `ppm` faster than the segment's (the host's).
    pub fn with_clock_drift_ppm(mut self, ppm: f64) -> Self {
        self.drift_ppm = ppm;
        self
    }

    /// Sync manager `n`: (start, length, control, enabled).
    fn sm(&self, n: u16) -> (u16, u16, u8, bool) {
        let base = reg::SM0 + 8 * n;
        (
            self.get16(base),
            self.get16(base + 2),
            self.mem[base as usize + 4],
            self.mem[base as usize + 6] & 1 != 0,
        )
    }

    fn refresh_al_status(&mut self) {
        let status = self.state as u16 | if self.error { 0x10 } else { 0 };
        self.put16(reg::AL_STATUS, status);
        self.put16(reg::AL_STATUS_CODE, self.code);
        // SM status bytes: the mailbox-full flag of SM0 (always emptied at once) and SM1.
        self.mem[reg::SM0 as usize + 5] = 0;
        self.mem[reg::SM0 as usize + 8 + 5] = if self.mailbox_response_full { 0x08 } else { 0 };
    }

    /// Read `buf.len()` bytes at `addr` (a physical-address command).
    pub fn read(&mut self, addr: u16, buf: &mut [u8], now_ns: u64) {
        if covers(addr, buf.len(), reg::DC_SYSTEM_TIME, 8) {
            let offset = self.get64(reg::DC_SYSTEM_TIME_OFFSET);
            let time = self.local_ns(now_ns).wrapping_add(offset);
            self.put64(reg::DC_SYSTEM_TIME, time);
        }
        let start = addr as usize;
        for (i, b) in buf.iter_mut().enumerate() {
            *b = self.mem.get(start + i).copied().unwrap_or(0);
        }
        let (mbx_in, mbx_in_len, _, enabled) = self.sm(1);
        if enabled
            && mbx_in_len > 0
            && covers(addr, buf.len(), mbx_in + mbx_in_len - 1, 1)
            && self.mailbox_response_full
        {
            self.mailbox_response_full = false;
            self.refresh_al_status();
        }
    }

    fn writable(at: usize) -> bool {
        let at = at as u16;
        let read_only =
            matches!(at, 0x0000..=0x000F | 0x0110..=0x0111 | 0x0130..=0x0135 | 0x0900..=0x091F);
        let sm_status = (reg::SM0..reg::SM0 + 0x80).contains(&at) && (at - reg::SM0) % 8 == 5;
        !(read_only || sm_status)
    }

    /// Write `data` at `addr` (a physical-address command), then act on what was written.
    pub fn write(&mut self, addr: u16, data: &[u8], now_ns: u64) {
        let start = addr as usize;
        for (i, &b) in data.iter().enumerate() {
            let at = start + i;
            if at < MEMORY_SIZE && Self::writable(at) {
                self.mem[at] = b;
            }
        }
        let len = data.len();
        if covers(addr, len, reg::AL_CONTROL, 1) {
            let control = self.get16(reg::AL_CONTROL);
            self.request_state((control & 0x0F) as u8, control & 0x10 != 0, now_ns);
        }
        if covers(addr, len, reg::SII_CONTROL + 1, 1) {
            self.sii_command();
        }
        if covers(addr, len, reg::DC_TIME_PORT0, 1) {
            self.latch_receive_times(now_ns);
        }
        let (mbx_out, mbx_out_len, _, enabled) = self.sm(0);
        if enabled && mbx_out_len > 0 && covers(addr, len, mbx_out + mbx_out_len - 1, 1) {
            self.mailbox_request();
        }
        let (outputs, outputs_len, _, enabled) = self.sm(2);
        if enabled && outputs_len > 0 && covers(addr, len, outputs + outputs_len - 1, 1) {
            self.outputs_written(now_ns);
        }
        self.refresh_al_status();
    }

    fn sii_command(&mut self) {
        let control = self.get16(reg::SII_CONTROL);
        if control & 0x0100 != 0 {
            let word = self.get32(reg::SII_ADDRESS) as usize;
            for i in 0..8 {
                let b = self.eeprom.get(word * 2 + i).copied().unwrap_or(0xFF);
                self.mem[reg::SII_DATA as usize + i] = b;
            }
        }
        // Commands complete at once; writes are refused (write-protected image): command
        // error where a write was asked.
        let error = if control & 0x0200 != 0 { 0x2000 } else { 0 };
        self.put16(reg::SII_CONTROL, 0x0040 | error | (control & 0x0001));
    }

    fn latch_receive_times(&mut self, now_ns: u64) {
        if !self.servo.config.distributed_clocks {
            return;
        }
        let port0 = self.local_ns(now_ns) + FORWARD_DELAY_NS * self.position as u64;
        // The frame comes back through port 1 after the rest of the bus and back.
        let port1 = if self.downstream > 0 {
            port0 + 2 * FORWARD_DELAY_NS * self.downstream as u64
        } else {
            0
        };
        self.mem[0x0900..0x0904].copy_from_slice(&(port0 as u32).to_le_bytes());
        self.mem[0x0904..0x0908].copy_from_slice(&(port1 as u32).to_le_bytes());
        self.mem[0x0908..0x0910].fill(0);
        self.put64(reg::DC_RECEIVE_TIME, port0);
    }

    fn mailbox_request(&mut self) {
        let (out_start, out_len, _, _) = self.sm(0);
        let (in_start, in_len, _, in_enabled) = self.sm(1);
        if !in_enabled || self.state == al_state::INIT {
            return;
        }
        let request = self.mem[out_start as usize..(out_start + out_len) as usize].to_vec();
        let mut response = vec![0u8; in_len as usize];
        let pre_op = self.state == al_state::PRE_OP;
        if coe::serve(&mut self.servo, pre_op, &request, &mut response) {
            self.mem[in_start as usize..(in_start + in_len) as usize].copy_from_slice(&response);
            self.mailbox_response_full = true;
        }
    }

    fn outputs_written(&mut self, now_ns: u64) {
        if self.state == al_state::OP {
            self.last_outputs_ns = now_ns;
            self.outputs_arrived = true;
        }
    }

    /// The outputs area (SM2), as the master last wrote it.
    pub fn outputs(&self) -> &[u8] {
        let (start, len, _, _) = self.sm(2);
        &self.mem[start as usize..(start + len) as usize]
    }

    /// Put the drive's inputs (TxPDO) into the inputs area (SM3).
    pub fn update_inputs(&mut self) {
        let (start, len, _, enabled) = self.sm(3);
        if enabled && self.state >= al_state::SAFE_OP {
            let (start, len) = (start as usize, len as usize);
            let mut inputs = vec![0u8; len];
            self.servo.inputs(&mut inputs);
            self.mem[start..start + len].copy_from_slice(&inputs);
        }
    }

    fn fail(&mut self, code: u16) {
        self.error = true;
        self.code = code;
    }

    fn request_state(&mut self, requested: u8, acknowledge: bool, now_ns: u64) {
        use al_state::*;
        if self.error {
            if acknowledge {
                self.error = false;
                self.code = 0;
            } else if requested != INIT {
                return;
            }
        }
        if requested == self.state {
            return;
        }
        if let Some((state, code)) = self.refused_state
            && state == requested
        {
            self.fail(code);
            return;
        }
        let from = self.state;
        match requested {
            INIT => {
                self.state = INIT;
                self.mailbox_response_full = false;
                self.servo.outputs_invalid(false);
            }
            PRE_OP if from == INIT => {
                let (o, ol, oc, oe) = self.sm(0);
                let (i, il, ic, ie) = self.sm(1);
                let ok = oe
                    && ie
                    && o == layout::MBX_OUT_START
                    && i == layout::MBX_IN_START
                    && ol == layout::MBX_SIZE
                    && il == layout::MBX_SIZE
                    && oc & 0x0F == 0x06
                    && ic & 0x0F == 0x02;
                if !ok {
                    return self.fail(al_code::INVALID_MAILBOX);
                }
                self.state = PRE_OP;
                self.servo.boot();
            }
            PRE_OP => {
                self.state = PRE_OP;
                self.servo.outputs_invalid(false);
            }
            BOOT => self.fail(al_code::NO_BOOTSTRAP),
            SAFE_OP if from == PRE_OP => {
                let (rx, tx) = self.servo.process_data_sizes();
                let (os, ol, _, oe) = self.sm(2);
                let (is, il, _, ie) = self.sm(3);
                if ol as usize != rx || (rx > 0 && (!oe || os != layout::OUTPUTS_START)) {
                    return self.fail(al_code::INVALID_OUTPUTS);
                }
                if il as usize != tx || (tx > 0 && (!ie || is != layout::INPUTS_START)) {
                    return self.fail(al_code::INVALID_INPUTS);
                }
                let sync = self.mem[reg::DC_SYNC_ACTIVE as usize];
                if sync & 0x03 == 0x03 && self.get32(reg::DC_SYNC0_CYCLE) == 0 {
                    return self.fail(al_code::INVALID_DC_SYNC);
                }
                self.state = SAFE_OP;
                self.update_inputs();
            }
            SAFE_OP if from == OP => {
                self.state = SAFE_OP;
                self.servo.outputs_invalid(false);
            }
            OP if from == SAFE_OP => {
                self.state = OP;
                self.last_outputs_ns = now_ns;
            }
            _ => self.fail(al_code::INVALID_STATE_CHANGE),
        }
    }

    /// The SYNC0 cycle time when SYNC0 is active (0x0981 bits 0 and 1) [ns].
    pub fn sync0_period_ns(&self) -> Option<u64> {
        let active = self.mem[reg::DC_SYNC_ACTIVE as usize] & 0x03 == 0x03;
        let cycle = self.get32(reg::DC_SYNC0_CYCLE) as u64;
        (active && cycle > 0 && self.state >= al_state::SAFE_OP).then_some(cycle)
    }

    /// SYNC0 pulses up to `now_ns` (0 before the start time), when SYNC0 is active: the pulses
    /// fall at the start time the master wrote (0x0990) plus whole cycles, on the system time.
    pub fn sync0_pulses(&self, now_ns: u64) -> Option<u64> {
        let cycle = self.sync0_period_ns()?;
        let system = self
            .local_ns(now_ns)
            .wrapping_add(self.get64(reg::DC_SYSTEM_TIME_OFFSET));
        let start = self.get64(reg::DC_SYNC_START_TIME);
        Some(if system < start {
            0
        } else {
            (system - start) / cycle + 1
        })
    }

    /// The process-data watchdog time, 0 when off [ns].
    pub fn watchdog_ns(&self) -> u64 {
        let (_, _, control, _) = self.sm(2);
        if control & 0x40 == 0 {
            return 0;
        }
        let divider = self.get16(reg::WATCHDOG_DIVIDER) as u64;
        // 25 MHz clock: (divider + 2) × 40 ns per watchdog increment.
        (divider + 2) * 40 * self.get16(reg::WATCHDOG_TIME_PD) as u64
    }

    /// Time passes with no frame: the process-data watchdog.
    pub fn tick(&mut self, now_ns: u64) {
        let watchdog = self.watchdog_ns();
        if self.state == al_state::OP
            && watchdog > 0
            && now_ns.saturating_sub(self.last_outputs_ns) > watchdog
        {
            self.state = al_state::SAFE_OP;
            self.fail(al_code::SM_WATCHDOG);
            self.servo.outputs_invalid(true);
            self.refresh_al_status();
        }
    }

    /// FMMU `n`: (logical start, length, physical start, read, write) when enabled.
    fn fmmu(&self, n: u16) -> Option<(u32, u16, u16, bool, bool)> {
        let base = reg::FMMU0 + 16 * n;
        let b = base as usize;
        if self.mem[b + 12] & 1 == 0 {
            return None;
        }
        Some((
            self.get32(base),
            self.get16(base + 4),
            self.get16(base + 8),
            self.mem[b + 11] & 1 != 0,
            self.mem[b + 11] & 2 != 0,
        ))
    }

    /// A logical command over `data` at logical address `logical`: read, write or both
    /// (`read`, `write`); returns the working-counter increment (ETG.1000.4 §5.4: +1 for a
    /// read, +2 for a write).
    pub fn logical(
        &mut self,
        logical: u32,
        data: &mut [u8],
        read: bool,
        write: bool,
        now_ns: u64,
    ) -> u16 {
        let (mut did_read, mut did_write) = (false, false);
        let start = logical as u64;
        let end = start + data.len() as u64;
        for n in 0..8 {
            let Some((ls, len, ps, r, w)) = self.fmmu(n) else {
                continue;
            };
            let (fs, fe) = (ls as u64, ls as u64 + len as u64);
            let (s, e) = (start.max(fs), end.min(fe));
            if s >= e || self.state < al_state::SAFE_OP {
                continue;
            }
            let (data_at, phys_at) = ((s - start) as usize, (ps as u64 + (s - fs)) as u16);
            let n_bytes = (e - s) as usize;
            if r && read {
                let mut chunk = vec![0u8; n_bytes];
                self.read(phys_at, &mut chunk, now_ns);
                data[data_at..data_at + n_bytes].copy_from_slice(&chunk);
                did_read = true;
            }
            if w && write {
                let chunk = data[data_at..data_at + n_bytes].to_vec();
                if self.state == al_state::OP {
                    self.write(phys_at, &chunk, now_ns);
                }
                did_write = true;
            }
        }
        did_read as u16 + 2 * did_write as u16
    }

    /// This drive's status for a tool's display: AL state, error flag, AL status code.
    pub fn al_status(&self) -> (u8, bool, u16) {
        (self.state, self.error, self.code)
    }
}

/// Re-exported for the segment: the error code a watchdog expiry leaves in the drive.
pub use servo::WATCHDOG_ERROR_CODE;
