//! Start-up recovery of a `run.mcap` a crash cut short, as `mcap recover` does: its whole
//! records are read back and written again as a complete file (the same schemas, channels,
//! messages, metadata and attachments, then the closing manifest as metadata, the summary
//! and the footer), replacing the torn one atomically. Readers that need the summary (the
//! Python `mcap` library's default, log-time-ordered iteration among them) then read it like
//! any other run. The run's manifest says what was done (`mcap_recovered`).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use mcap::records::{MessageHeader, Record};

use crate::telemetry::mcap_run::McapError;

/// What recovering a torn file did.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Recovered {
    /// Messages kept (every one in a whole chunk).
    pub messages: u64,
    /// Bytes of the torn tail dropped (a record the crash cut short, or nothing).
    pub dropped_bytes: u64,
}

const OP_FOOTER: u8 = 0x02;

/// The length of the longest prefix of `bytes` made of MCAP's magic and whole records, and
/// whether the file is complete (its footer and closing magic there).
pub(super) fn whole_prefix(bytes: &[u8]) -> (usize, bool) {
    let magic = mcap::MAGIC.len();
    if !bytes.starts_with(mcap::MAGIC) {
        return (0, false);
    }
    let mut at = magic;
    while let Some(head) = bytes.get(at..at + 9) {
        let op = head[0];
        let length = u64::from_le_bytes(head[1..9].try_into().unwrap_or_default());
        let Some(end) = usize::try_from(length)
            .ok()
            .and_then(|l| (at + 9).checked_add(l))
            .filter(|&end| end <= bytes.len())
        else {
            break;
        };
        at = end;
        if op == OP_FOOTER {
            let complete = bytes.get(at..) == Some(mcap::MAGIC);
            return (at, complete);
        }
    }
    (at, false)
}

/// Recover `path` if it is torn, ending it with `closing` as the `manifest` metadata record;
/// `None` when it was complete already.
pub(super) fn recover(
    path: &Path,
    closing: BTreeMap<String, String>,
) -> Result<Option<Recovered>, McapError> {
    let bytes = std::fs::read(path)?;
    let (whole, complete) = whole_prefix(&bytes);
    if complete {
        return Ok(None);
    }
    if whole == 0 {
        return Err(McapError::new("no MCAP header: nothing to recover"));
    }
    let aside = path.with_extension("mcap.recovering");
    let handle = File::create(&aside)?;
    let messages = match rewrite(
        &bytes[..whole],
        BufWriter::new(handle.try_clone()?),
        closing,
    ) {
        Ok(n) => n,
        Err(e) => {
            let _ = std::fs::remove_file(&aside);
            return Err(e);
        }
    };
    handle.sync_all()?;
    std::fs::rename(&aside, path)?;
    Ok(Some(Recovered {
        messages,
        dropped_bytes: (bytes.len() - whole) as u64,
    }))
}

/// Write the records of `whole` (whole records only) again as a complete file on `out`; the
/// messages written.
fn rewrite(
    whole: &[u8],
    out: BufWriter<File>,
    closing: BTreeMap<String, String>,
) -> Result<u64, McapError> {
    let mut records = mcap::read::ChunkFlattener::new(whole)?;
    let header = match records.next() {
        Some(Ok(Record::Header(h))) => h,
        _ => return Err(McapError::new("the file does not start with a header")),
    };
    let mut writer = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Lz4))
        .profile(header.profile)
        .library(header.library)
        .create(out)?;
    let mut schemas: BTreeMap<u16, u16> = BTreeMap::new();
    let mut channels: BTreeMap<u16, u16> = BTreeMap::new();
    let mut messages = 0u64;
    // The first record that does not read is where the file was torn: stop there.
    for record in records.map_while(Result::ok) {
        match record {
            Record::Schema { header, data } => {
                if let std::collections::btree_map::Entry::Vacant(e) = schemas.entry(header.id) {
                    e.insert(writer.add_schema(&header.name, &header.encoding, &data)?);
                }
            }
            Record::Channel(c) => {
                if channels.contains_key(&c.id) {
                    continue;
                }
                // Schema 0 means none; any other must have been seen (the writer's order).
                let schema = match c.schema_id {
                    0 => 0,
                    id => *schemas
                        .get(&id)
                        .ok_or_else(|| McapError::new("a channel before its schema"))?,
                };
                let id = writer.add_channel(schema, &c.topic, &c.message_encoding, &c.metadata)?;
                channels.insert(c.id, id);
            }
            Record::Message { header, data } => {
                let Some(&channel_id) = channels.get(&header.channel_id) else {
                    continue;
                };
                writer.write_to_known_channel(
                    &MessageHeader {
                        channel_id,
                        ..header
                    },
                    &data,
                )?;
                messages += 1;
            }
            Record::Attachment { header, data, .. } => writer.attach(&mcap::Attachment {
                log_time: header.log_time,
                create_time: header.create_time,
                name: header.name,
                media_type: header.media_type,
                data,
            })?,
            Record::Metadata(m) => writer.write_metadata(&m)?,
            // Indexes, statistics and the like are written afresh by the summary.
            _ => {}
        }
    }
    writer.write_metadata(&mcap::records::Metadata {
        name: "manifest".into(),
        metadata: closing,
    })?;
    writer.finish()?;
    writer.into_inner().flush()?;
    Ok(messages)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A run file as the recorder writes it, `flushes` chunks of 40 messages, without its
    /// summary (a kill after the last flush), plus `tail` bytes of a torn record.
    fn torn_file(dir: &Path, flushes: u32, tail: &[u8]) -> std::path::PathBuf {
        let path = dir.join("run.mcap");
        let file = File::create(&path).unwrap();
        let mut w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Lz4))
            .library("trident test")
            .create(super::super::whole_records::WholeRecords::new(file))
            .unwrap();
        w.write_metadata(&mcap::records::Metadata {
            name: "run".into(),
            metadata: BTreeMap::from([("status".into(), "recording".into())]),
        })
        .unwrap();
        w.attach(&mcap::Attachment {
            log_time: 1,
            create_time: 1,
            name: "robot.toml".into(),
            media_type: "application/toml".into(),
            data: std::borrow::Cow::Borrowed(b"[robot]"),
        })
        .unwrap();
        let schema = w.add_schema("s", "jsonschema", b"{}").unwrap();
        let channel = w
            .add_channel(schema, "/trident/state", "json", &BTreeMap::new())
            .unwrap();
        for k in 0..flushes * 40 {
            w.write_to_known_channel(
                &MessageHeader {
                    channel_id: channel,
                    sequence: k,
                    log_time: k as u64,
                    publish_time: k as u64,
                },
                format!("{{\"seq\":{k}}}").as_bytes(),
            )
            .unwrap();
            if k % 40 == 39 {
                w.flush().unwrap();
            }
        }
        // What a kill leaves: the writer never finishes (forgetting it skips its Drop, which
        // would write the summary).
        std::mem::forget(w);
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(&path)
            .unwrap();
        f.write_all(tail).unwrap();
        path
    }

    #[test]
    fn a_torn_file_is_rewritten_complete_with_every_whole_message_and_its_metadata() {
        let dir = tempfile::tempdir().unwrap();
        // A chunk's opcode and a length running past the end: what a cut write leaves.
        let mut tail = vec![0x06];
        tail.extend_from_slice(&5000u64.to_le_bytes());
        tail.extend_from_slice(&[0xAB; 100]);
        let path = torn_file(dir.path(), 5, &tail);
        assert!(mcap::Summary::read(&std::fs::read(&path).unwrap()).is_err());
        let closing = BTreeMap::from([("status".into(), "interrupted".into())]);
        let done = recover(&path, closing).unwrap().unwrap();
        assert_eq!(
            done,
            Recovered {
                messages: 200,
                dropped_bytes: tail.len() as u64
            }
        );
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(whole_prefix(&bytes), (bytes.len() - 8, true));
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        assert_eq!(summary.stats.unwrap().message_count, 200);
        let names: Vec<String> = summary
            .metadata_indexes
            .iter()
            .map(|m| m.name.clone())
            .collect();
        assert_eq!(names, ["run", "manifest"]);
        assert_eq!(summary.attachment_indexes.len(), 1);
        let seqs: Vec<u32> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(|m| m.unwrap().sequence)
            .collect();
        assert_eq!(seqs, (0..200).collect::<Vec<_>>());
        // Done once: a complete file is left alone.
        assert_eq!(recover(&path, BTreeMap::new()).unwrap(), None);
    }

    #[test]
    fn a_file_killed_at_a_record_boundary_drops_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let path = torn_file(dir.path(), 2, &[]);
        let done = recover(&path, BTreeMap::new()).unwrap().unwrap();
        assert_eq!(done.messages, 80);
        assert_eq!(done.dropped_bytes, 0);
    }

    #[test]
    fn a_file_without_a_header_is_not_recovered() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.mcap");
        std::fs::write(&path, b"\x89MC").unwrap();
        assert!(recover(&path, BTreeMap::new()).is_err());
        assert_eq!(std::fs::read(&path).unwrap(), b"\x89MC", "left as it was");
    }
}
