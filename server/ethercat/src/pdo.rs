//! The process data Trident maps on every drive (ETG.1000.6 PDO mapping, CiA 402 objects), and
//! its packing: no allocation, fixed sizes.

/// An object in a PDO: index, sub-index, bits.
pub type MappedObject = (u16, u8, u8);

/// RxPDO 0x1600 (master → drive): controlword, target torque, modes of operation.
pub const RX_MAPPING: [MappedObject; 3] = [(0x6040, 0, 16), (0x6071, 0, 16), (0x6060, 0, 8)];
/// TxPDO 0x1A00 (drive → master): statusword, position actual, velocity actual, torque
/// actual, error code, modes of operation display.
pub const TX_MAPPING: [MappedObject; 6] = [
    (0x6041, 0, 16),
    (0x6064, 0, 32),
    (0x606C, 0, 32),
    (0x6077, 0, 16),
    (0x603F, 0, 16),
    (0x6061, 0, 8),
];
/// The RxPDO's mapping object.
pub const RX_PDO: u16 = 0x1600;
/// The TxPDO's mapping object.
pub const TX_PDO: u16 = 0x1A00;
/// RxPDO assignment of SM2.
pub const RX_ASSIGN: u16 = 0x1C12;
/// TxPDO assignment of SM3.
pub const TX_ASSIGN: u16 = 0x1C13;

/// Bytes of outputs per drive.
pub const RX_BYTES: usize = 5;
/// Bytes of inputs per drive.
pub const TX_BYTES: usize = 15;

/// A mapping entry as object 0x16xx/0x1Axx holds it: index << 16 | sub << 8 | bits.
pub fn mapping_entry((index, sub, bits): MappedObject) -> u32 {
    (index as u32) << 16 | (sub as u32) << 8 | bits as u32
}

/// One drive's outputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Outputs {
    /// 0x6040.
    pub controlword: u16,
    /// 0x6071 [per mille of rated torque].
    pub target_torque: i16,
    /// 0x6060.
    pub mode: i8,
}

impl Outputs {
    /// Into the drive's output bytes (little endian, in mapping order).
    pub fn pack(&self, out: &mut [u8]) {
        out[0..2].copy_from_slice(&self.controlword.to_le_bytes());
        out[2..4].copy_from_slice(&self.target_torque.to_le_bytes());
        out[4] = self.mode as u8;
    }
}

/// One drive's inputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Inputs {
    /// 0x6041.
    pub statusword: u16,
    /// 0x6064 [increments].
    pub position: i32,
    /// 0x606C [increments/s].
    pub velocity: i32,
    /// 0x6077 [per mille of rated torque].
    pub torque: i16,
    /// 0x603F.
    pub error_code: u16,
    /// 0x6061.
    pub mode_display: i8,
}

impl Inputs {
    /// From the drive's input bytes; `None` when fewer than [`TX_BYTES`].
    pub fn unpack(data: &[u8]) -> Option<Self> {
        if data.len() < TX_BYTES {
            return None;
        }
        let u16_at = |i: usize| u16::from_le_bytes([data[i], data[i + 1]]);
        let i32_at =
            |i: usize| i32::from_le_bytes([data[i], data[i + 1], data[i + 2], data[i + 3]]);
        Some(Self {
            statusword: u16_at(0),
            position: i32_at(2),
            velocity: i32_at(6),
            torque: u16_at(10) as i16,
            error_code: u16_at(12),
            mode_display: data[14] as i8,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_follow_the_mappings() {
        let bits = |m: &[MappedObject]| m.iter().map(|e| e.2 as usize).sum::<usize>() / 8;
        assert_eq!(bits(&RX_MAPPING), RX_BYTES);
        assert_eq!(bits(&TX_MAPPING), TX_BYTES);
        assert_eq!(mapping_entry(RX_MAPPING[1]), 0x6071_0010);
    }

    #[test]
    fn outputs_and_inputs_round_trip_the_wire_layout() {
        let mut out = [0u8; RX_BYTES];
        Outputs {
            controlword: 0x000F,
            target_torque: -250,
            mode: 10,
        }
        .pack(&mut out);
        assert_eq!(out, [0x0F, 0x00, 0x06, 0xFF, 10]);
        let mut data = [0u8; TX_BYTES];
        data[0..2].copy_from_slice(&0x0237u16.to_le_bytes());
        data[2..6].copy_from_slice(&(-123_456i32).to_le_bytes());
        data[6..10].copy_from_slice(&(7_000i32).to_le_bytes());
        data[10..12].copy_from_slice(&(-31i16).to_le_bytes());
        data[12..14].copy_from_slice(&0x2310u16.to_le_bytes());
        data[14] = 10;
        let i = Inputs::unpack(&data).unwrap();
        assert_eq!(
            (i.statusword, i.position, i.velocity),
            (0x0237, -123_456, 7_000)
        );
        assert_eq!((i.torque, i.error_code, i.mode_display), (-31, 0x2310, 10));
        assert!(Inputs::unpack(&data[..14]).is_none());
    }
}
