//! The slave information interface (SII) EEPROM image of a simulated drive (ETG.1000.6 §5.4,
//! ETG.2010): the fixed words (identity, mailbox), then the categories a master reads.

use crate::servo::Identity;

/// Where the mailboxes and process data live in the ESC's process RAM, and their sizes [bytes].
pub mod layout {
    /// SM0: the master's write mailbox (requests).
    pub const MBX_OUT_START: u16 = 0x1000;
    /// SM1: the master's read mailbox (responses).
    pub const MBX_IN_START: u16 = 0x1080;
    /// Both mailboxes' size [bytes].
    pub const MBX_SIZE: u16 = 128;
    /// SM2: outputs (RxPDO).
    pub const OUTPUTS_START: u16 = 0x1100;
    /// SM3: inputs (TxPDO).
    pub const INPUTS_START: u16 = 0x1180;
}

/// Category types (ETG.1000.6 Table 19).
mod category {
    pub const STRINGS: u16 = 10;
    pub const GENERAL: u16 = 30;
    pub const FMMU: u16 = 40;
    pub const SYNC_MANAGER: u16 = 41;
    pub const END: u16 = 0xFFFF;
}

/// CRC-8 of the first seven words (polynomial x⁸+x²+x+1, initial 0xFF), ETG.1000.6 §5.4.
pub fn configuration_checksum(bytes: &[u8]) -> u8 {
    let mut crc = 0xFFu8;
    for &b in bytes {
        crc ^= b;
        for _ in 0..8 {
            crc = if crc & 0x80 != 0 {
                (crc << 1) ^ 0x07
            } else {
                crc << 1
            };
        }
    }
    crc
}

fn push_category(image: &mut Vec<u8>, kind: u16, mut data: Vec<u8>) {
    if data.len() % 2 == 1 {
        data.push(0);
    }
    image.extend_from_slice(&kind.to_le_bytes());
    image.extend_from_slice(&((data.len() / 2) as u16).to_le_bytes());
    image.extend_from_slice(&data);
}

/// The EEPROM image of a CiA 402 servo drive with CoE, named `name`.
pub fn image(identity: &Identity, name: &str) -> Vec<u8> {
    let mut image = vec![0u8; 0x80];
    let w = |image: &mut Vec<u8>, word: usize, value: u16| {
        image[word * 2..word * 2 + 2].copy_from_slice(&value.to_le_bytes());
    };
    // PDI control: 0x05 (SPI-less "digital I/O"); irrelevant to the master but never zero.
    w(&mut image, 0x0000, 0x0005);
    let checksum = configuration_checksum(&image[0..14]);
    w(&mut image, 0x0007, checksum as u16);
    for (word, value) in [
        (0x0008, identity.vendor_id),
        (0x000A, identity.product_code),
        (0x000C, identity.revision),
        (0x000E, identity.serial),
    ] {
        w(&mut image, word, value as u16);
        w(&mut image, word + 1, (value >> 16) as u16);
    }
    use layout::*;
    for (word, value) in [
        // Bootstrap mailboxes: the same areas (no firmware update offered).
        (0x0014, MBX_OUT_START),
        (0x0015, MBX_SIZE),
        (0x0016, MBX_IN_START),
        (0x0017, MBX_SIZE),
        (0x0018, MBX_OUT_START),
        (0x0019, MBX_SIZE),
        (0x001A, MBX_IN_START),
        (0x001B, MBX_SIZE),
        // Mailbox protocols: CoE only.
        (0x001C, 0x0004),
        // Size: 2 KiB = 16 kbit → (16 − 1); version 1.
        (0x003E, 15),
        (0x003F, 1),
    ] {
        w(&mut image, word, value);
    }

    let mut strings = vec![1u8, name.len() as u8];
    strings.extend_from_slice(name.as_bytes());
    push_category(&mut image, category::STRINGS, strings);

    let mut general = vec![0u8; 32];
    general[2] = 1; // order code: string 1 (what masters show as the name)
    general[3] = 1; // name: string 1
    // CoE details: SDO, SDO info, PDO assign, PDO configuration (no complete access).
    general[5] = 0b0000_1111;
    push_category(&mut image, category::GENERAL, general);

    // FMMU usage: 0 outputs, 1 inputs, 2 mailbox status.
    push_category(&mut image, category::FMMU, vec![1, 2, 3, 0]);

    let mut sync_managers = Vec::new();
    for (start, length, control, usage) in [
        (MBX_OUT_START, MBX_SIZE, 0x26u8, 1u8),
        (MBX_IN_START, MBX_SIZE, 0x22, 2),
        // Outputs: buffered, master writes, with the watchdog trigger; length set by mapping.
        (OUTPUTS_START, 0, 0x64, 3),
        (INPUTS_START, 0, 0x20, 4),
    ] {
        sync_managers.extend_from_slice(&start.to_le_bytes());
        sync_managers.extend_from_slice(&length.to_le_bytes());
        sync_managers.extend_from_slice(&[control, 0, 0x01, usage]);
    }
    push_category(&mut image, category::SYNC_MANAGER, sync_managers);
    image.extend_from_slice(&category::END.to_le_bytes());
    image.resize(2048, 0xFF);
    image
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_checksum_agrees_with_bitwise_long_division() {
        let mut state = 0x2545_f491_u32;
        for _ in 0..200 {
            let mut bytes = [0u8; 14];
            for b in &mut bytes {
                state ^= state << 13;
                state ^= state >> 17;
                state ^= state << 5;
                *b = state as u8;
            }
            assert_eq!(configuration_checksum(&bytes), crc_ref(&bytes), "{bytes:?}");
        }
    }

    fn crc_ref(bytes: &[u8]) -> u8 {
        // Bitwise long division, MSB first, of the message with init 0xFF (a second method).
        let mut reg: u16 = 0xFF;
        for &b in bytes {
            for i in (0..8).rev() {
                let bit = (b >> i) & 1;
                let top = ((reg >> 7) & 1) as u8;
                reg = (reg << 1) & 0xFF;
                if top ^ bit == 1 {
                    reg ^= 0x07;
                }
            }
        }
        reg as u8
    }

    #[test]
    fn the_image_carries_identity_mailboxes_and_categories() {
        let id = Identity {
            vendor_id: 0x1234_5678,
            product_code: 0x0000_0402,
            revision: 3,
            serial: 77,
        };
        let image = image(&id, "servo");
        let word = |w: usize| u16::from_le_bytes([image[w * 2], image[w * 2 + 1]]);
        assert_eq!(
            word(0x0008) as u32 | (word(0x0009) as u32) << 16,
            0x1234_5678
        );
        assert_eq!(word(0x000E), 77);
        assert_eq!(word(0x0018), layout::MBX_OUT_START);
        assert_eq!(word(0x001C), 4);
        // The first category is the strings, the name as string 1.
        assert_eq!(word(0x0040), category::STRINGS);
        assert_eq!(&image[0x84..0x86], &[1, 5]);
        assert_eq!(&image[0x86..0x8B], b"servo");
        assert_eq!(configuration_checksum(&image[0..14]) as u16, word(0x0007));
    }
}
