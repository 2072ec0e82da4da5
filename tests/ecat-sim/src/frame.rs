//! EtherCAT frames (ETG.1000.4 §5): the Ethernet header, the EtherCAT header and the datagrams,
//! each passed through every slave in bus order as the frame travels the ring.

use crate::esc::Esc;

/// The EtherType of EtherCAT.
pub const ETHERTYPE: u16 = 0x88A4;

/// Datagram commands (ETG.1000.4 Table 13).
pub mod command {
    /// No operation.
    pub const NOP: u8 = 0;
    /// Auto-increment physical read.
    pub const APRD: u8 = 1;
    /// Auto-increment physical write.
    pub const APWR: u8 = 2;
    /// Auto-increment physical read-write.
    pub const APRW: u8 = 3;
    /// Configured-address physical read.
    pub const FPRD: u8 = 4;
    /// Configured-address physical write.
    pub const FPWR: u8 = 5;
    /// Configured-address physical read-write.
    pub const FPRW: u8 = 6;
    /// Broadcast read.
    pub const BRD: u8 = 7;
    /// Broadcast write.
    pub const BWR: u8 = 8;
    /// Broadcast read-write.
    pub const BRW: u8 = 9;
    /// Logical read.
    pub const LRD: u8 = 10;
    /// Logical write.
    pub const LWR: u8 = 11;
    /// Logical read-write.
    pub const LRW: u8 = 12;
    /// Auto-increment read, multiple write.
    pub const ARMW: u8 = 13;
    /// Configured-address read, multiple write.
    pub const FRMW: u8 = 14;
}

/// Whether an EtherCAT frame carries a logical read-write (the cyclic process data).
pub fn carries_process_data(frame: &[u8]) -> bool {
    if frame.len() < 16 || u16::from_be_bytes([frame[12], frame[13]]) != ETHERTYPE {
        return false;
    }
    let end =
        (16 + (u16::from_le_bytes([frame[14], frame[15]]) & 0x07FF) as usize).min(frame.len());
    let mut at = 16;
    while at + 12 <= end {
        if frame[at] == command::LRW {
            return true;
        }
        let len_field = u16::from_le_bytes([frame[at + 6], frame[at + 7]]);
        at += 12 + (len_field & 0x07FF) as usize;
        if len_field & 0x8000 == 0 {
            break;
        }
    }
    false
}

/// What one frame did, for the segment's counters and fault injection.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FrameSummary {
    /// Datagrams in the frame.
    pub datagrams: usize,
    /// Whether a logical read-write (process data) was among them.
    pub process_data: bool,
}

/// Why a frame is not answered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameError {
    /// Not an EtherCAT frame (another EtherType, or sent by a slave).
    NotForUs,
    /// Malformed: a datagram runs past the frame.
    Malformed,
}

/// Pass `frame` (a whole Ethernet frame) through `slaves` in place at segment time `now_ns`,
/// and turn it into the frame the last slave returns (source MAC bit 1 set, as ESCs do).
/// `wkc_fault` zeroes the working counter of process-data datagrams (fault injection).
pub fn process(
    frame: &mut [u8],
    slaves: &mut [Esc],
    now_ns: u64,
    wkc_fault: bool,
) -> Result<FrameSummary, FrameError> {
    if frame.len() < 16 || u16::from_be_bytes([frame[12], frame[13]]) != ETHERTYPE {
        return Err(FrameError::NotForUs);
    }
    if frame[6] & 0x02 != 0 {
        // Already passed a slave controller (our own reply seen on the tap).
        return Err(FrameError::NotForUs);
    }
    let header = u16::from_le_bytes([frame[14], frame[15]]);
    let (length, kind) = ((header & 0x07FF) as usize, header >> 12);
    if kind != 1 || 16 + length > frame.len() {
        return Err(FrameError::Malformed);
    }
    let mut summary = FrameSummary::default();
    let mut at = 16;
    let end = 16 + length;
    loop {
        if at + 12 > end {
            return Err(FrameError::Malformed);
        }
        let cmd = frame[at];
        let len_field = u16::from_le_bytes([frame[at + 6], frame[at + 7]]);
        let data_len = (len_field & 0x07FF) as usize;
        let more = len_field & 0x8000 != 0;
        let data_start = at + 10;
        let wkc_at = data_start + data_len;
        if wkc_at + 2 > end {
            return Err(FrameError::Malformed);
        }
        let (head, rest) = frame.split_at_mut(data_start);
        let (data, tail) = rest.split_at_mut(data_len);
        let address = &mut head[at + 2..at + 6];
        let mut wkc = u16::from_le_bytes([tail[0], tail[1]]);
        wkc = wkc.wrapping_add(datagram(cmd, address, data, slaves, now_ns));
        if cmd == command::LRW {
            summary.process_data = true;
            if wkc_fault {
                wkc = 0;
            }
        }
        tail[0..2].copy_from_slice(&wkc.to_le_bytes());
        summary.datagrams += 1;
        at = wkc_at + 2;
        if !more {
            break;
        }
    }
    frame[6] |= 0x02;
    Ok(summary)
}

/// One datagram through every slave; returns the working-counter increment.
fn datagram(cmd: u8, address: &mut [u8], data: &mut [u8], slaves: &mut [Esc], now_ns: u64) -> u16 {
    use command::*;
    let adp = u16::from_le_bytes([address[0], address[1]]);
    let ado = u16::from_le_bytes([address[2], address[3]]);
    let logical = u32::from_le_bytes([address[0], address[1], address[2], address[3]]);
    let mut wkc = 0u16;
    let mut position = adp;
    // FRMW: the addressed slave reads; every other one writes what arrives.
    let frmw_reader = slaves.iter().position(|s| s.station_address() == adp);
    for (i, slave) in slaves.iter_mut().enumerate() {
        let auto_hit = position == 0;
        let fixed_hit = slave.station_address() == adp;
        match cmd {
            APRD | FPRD if (cmd == APRD && auto_hit) || (cmd == FPRD && fixed_hit) => {
                slave.read(ado, data, now_ns);
                wkc += 1;
            }
            APWR | FPWR if (cmd == APWR && auto_hit) || (cmd == FPWR && fixed_hit) => {
                slave.write(ado, data, now_ns);
                wkc += 1;
            }
            APRW | FPRW if (cmd == APRW && auto_hit) || (cmd == FPRW && fixed_hit) => {
                let written = data.to_vec();
                slave.read(ado, data, now_ns);
                slave.write(ado, &written, now_ns);
                wkc += 3;
            }
            BRD => {
                let mut mine = vec![0u8; data.len()];
                slave.read(ado, &mut mine, now_ns);
                for (d, m) in data.iter_mut().zip(mine) {
                    *d |= m;
                }
                wkc += 1;
            }
            BWR => {
                slave.write(ado, data, now_ns);
                wkc += 1;
            }
            BRW => {
                let written = data.to_vec();
                let mut mine = vec![0u8; data.len()];
                slave.read(ado, &mut mine, now_ns);
                slave.write(ado, &written, now_ns);
                for (d, m) in data.iter_mut().zip(mine) {
                    *d |= m;
                }
                wkc += 3;
            }
            LRD | LWR | LRW => {
                wkc += slave.logical(logical, data, cmd != LWR, cmd != LRD, now_ns);
            }
            ARMW => {
                if auto_hit {
                    slave.read(ado, data, now_ns);
                } else {
                    slave.write(ado, data, now_ns);
                }
                wkc += 1;
            }
            FRMW => {
                if frmw_reader == Some(i) {
                    slave.read(ado, data, now_ns);
                } else {
                    slave.write(ado, data, now_ns);
                }
                wkc += 1;
            }
            _ => {}
        }
        position = position.wrapping_add(1);
    }
    if matches!(cmd, APRD | APWR | APRW | ARMW) {
        address[0..2].copy_from_slice(&position.to_le_bytes());
    }
    wkc
}
