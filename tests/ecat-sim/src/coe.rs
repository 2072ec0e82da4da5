//! CAN application protocol over EtherCAT (CoE, ETG.1000.6 §5.6): the SDO server behind the
//! mailbox — expedited and normal download, expedited and normal upload, abort.

use crate::servo::Servo;

/// Mailbox type of CoE in the mailbox header.
const MAILBOX_TYPE_COE: u8 = 3;
/// CoE services.
const SERVICE_SDO_REQUEST: u16 = 2;
const SERVICE_SDO_RESPONSE: u16 = 3;

/// Answer one mailbox request `request` (the whole SM0 area) into `response` (the whole SM1
/// area). Returns false when there is nothing to answer (not CoE, or not an SDO request).
pub fn serve(servo: &mut Servo, pre_op: bool, request: &[u8], response: &mut [u8]) -> bool {
    if request.len() < 16 {
        return false;
    }
    let length = u16::from_le_bytes([request[0], request[1]]) as usize;
    let mailbox_type = request[5] & 0x0F;
    let counter = request[5] & 0x70;
    if mailbox_type != MAILBOX_TYPE_COE || length < 10 || 6 + length > request.len() {
        return false;
    }
    let coe = u16::from_le_bytes([request[6], request[7]]);
    if coe >> 12 != SERVICE_SDO_REQUEST {
        return false;
    }
    let sdo = &request[8..6 + length];
    let command = sdo[0];
    let index = u16::from_le_bytes([sdo[1], sdo[2]]);
    let sub = sdo[3];
    response.fill(0);
    let mut body = [0u8; 8];
    body[1..3].copy_from_slice(&index.to_le_bytes());
    body[3] = sub;
    let mut extra: Vec<u8> = Vec::new();
    let complete_access = command & 0x10 != 0;
    let result = match command >> 5 {
        // Complete access is not offered (the SII says so): "unsupported access".
        _ if complete_access => Err(0x0601_0000),
        // Initiate download.
        1 => {
            let data: &[u8] = if command & 0x02 != 0 {
                let unused = if command & 0x01 != 0 {
                    ((command >> 2) & 0x03) as usize
                } else {
                    0
                };
                &sdo[4..8 - unused]
            } else {
                let size = u32::from_le_bytes([sdo[4], sdo[5], sdo[6], sdo[7]]) as usize;
                &sdo[8..(8 + size).min(sdo.len())]
            };
            servo.download(index, sub, data, pre_op).map(|()| {
                body[0] = 0x60;
            })
        }
        // Initiate upload.
        2 => servo.upload(index, sub).and_then(|value| {
            if value.len() <= 4 {
                body[0] = 0x43 | (((4 - value.len()) as u8) << 2);
                body[4..4 + value.len()].copy_from_slice(&value);
                Ok(())
            } else if value.len() <= response.len() - 16 {
                body[0] = 0x41;
                body[4..8].copy_from_slice(&(value.len() as u32).to_le_bytes());
                extra = value;
                Ok(())
            } else {
                // Segmented transfer is not offered: "general error".
                Err(0x0800_0000)
            }
        }),
        // Unknown command specifier.
        _ => Err(0x0504_0001),
    };
    if let Err(code) = result {
        body[0] = 0x80;
        body[4..8].copy_from_slice(&code.to_le_bytes());
        extra.clear();
    }
    let length = 2 + 8 + extra.len();
    response[0..2].copy_from_slice(&(length as u16).to_le_bytes());
    response[5] = MAILBOX_TYPE_COE | counter;
    response[6..8].copy_from_slice(&(SERVICE_SDO_RESPONSE << 12).to_le_bytes());
    response[8..16].copy_from_slice(&body);
    response[16..16 + extra.len()].copy_from_slice(&extra);
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::servo::{ServoConfig, abort};

    fn request(command: u8, index: u16, sub: u8, data: [u8; 4]) -> Vec<u8> {
        let mut r = vec![0u8; 128];
        r[0] = 10;
        r[5] = 0x13;
        r[6..8].copy_from_slice(&(SERVICE_SDO_REQUEST << 12).to_le_bytes());
        r[8] = command;
        r[9..11].copy_from_slice(&index.to_le_bytes());
        r[11] = sub;
        r[12..16].copy_from_slice(&data);
        r
    }

    #[test]
    fn expedited_upload_download_and_abort() {
        let mut servo = Servo::new(ServoConfig::robot_axis(2));
        let mut response = vec![0u8; 128];
        assert!(serve(
            &mut servo,
            true,
            &request(0x40, 0x1018, 4, [0; 4]),
            &mut response
        ));
        assert_eq!(response[8], 0x43, "expedited, size indicated, 4 bytes");
        assert_eq!(&response[12..16], &3u32.to_le_bytes());
        assert_eq!(response[5], 0x13, "CoE, the request's counter");
        // Download 1 byte (n = 3 unused).
        assert!(serve(
            &mut servo,
            true,
            &request(0x2F, 0x6060, 0, [10, 0, 0, 0]),
            &mut response
        ));
        assert_eq!(response[8], 0x60);
        serve(
            &mut servo,
            true,
            &request(0x40, 0x6060, 0, [0; 4]),
            &mut response,
        );
        assert_eq!((response[8], response[12]), (0x4F, 10));
        // A read-only object aborts with its code.
        serve(
            &mut servo,
            true,
            &request(0x2B, 0x6041, 0, [0; 4]),
            &mut response,
        );
        assert_eq!(response[8], 0x80);
        assert_eq!(&response[12..16], &abort::READ_ONLY.to_le_bytes());
    }

    #[test]
    fn a_long_value_comes_in_a_normal_upload() {
        let mut servo = Servo::new(ServoConfig::robot_axis(0));
        let mut response = vec![0u8; 128];
        serve(
            &mut servo,
            true,
            &request(0x40, 0x1008, 0, [0; 4]),
            &mut response,
        );
        assert_eq!(response[8], 0x41);
        let size = u32::from_le_bytes(response[12..16].try_into().unwrap()) as usize;
        assert_eq!(&response[16..16 + size], b"Trident sim servo 1");
    }
}
