//! The file under a run's MCAP writer: bytes reach the disk only at record boundaries, each
//! batch in one `write`, so a server killed at any moment leaves a file that ends where a
//! record ends.
//!
//! Why: the `mcap` writer starts a chunk with a placeholder length (`u64::MAX`) and seeks back
//! to fill it in when the chunk closes. Written straight to the file, a kill mid-chunk leaves
//! that placeholder on disk, and readers that trust record lengths stop there
//! (`RecordLengthLimitExceeded` in the Python `mcap` library) and, in log-time order, yield
//! nothing at all. Here the open chunk stays in memory, where the seek back lands, and goes to
//! the file whole, length first, when the writer flushes (it does so only after closing a
//! chunk, at every [`super::mcap_writer::OpenMcap::sync`], and after the summary).
//!
//! A kill that interrupts the one `write` can still leave a short last record (Linux lets a
//! fatal signal end a large write early); its length field is the true one, so readers see a
//! truncated record, and start-up recovery ([`super::mcap_recover`]) drops it.

use std::fs::File;
use std::io::{self, Seek, SeekFrom, Write};

/// A file written at record boundaries only (see the module docs).
pub(super) struct WholeRecords {
    file: File,
    /// Bytes already in the file (never seeked into again).
    committed: u64,
    /// Bytes written since, not yet in the file.
    pending: Vec<u8>,
    /// The write position within `pending`.
    cursor: usize,
}

impl WholeRecords {
    /// Records written to `file` (empty, positioned at its start).
    pub(super) fn new(file: File) -> Self {
        Self {
            file,
            committed: 0,
            pending: Vec::with_capacity(1 << 16),
            cursor: 0,
        }
    }

    /// Put what is pending into the file, in one write.
    fn commit(&mut self) -> io::Result<()> {
        if self.pending.is_empty() {
            return Ok(());
        }
        self.file.write_all(&self.pending)?;
        self.committed += self.pending.len() as u64;
        self.pending.clear();
        self.cursor = 0;
        Ok(())
    }
}

impl Write for WholeRecords {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let end = self.cursor + buf.len();
        if end > self.pending.len() {
            self.pending.resize(end, 0);
        }
        self.pending[self.cursor..end].copy_from_slice(buf);
        self.cursor = end;
        Ok(buf.len())
    }

    /// The `mcap` writer flushes only at a record boundary: commit.
    fn flush(&mut self) -> io::Result<()> {
        self.commit()?;
        self.file.flush()
    }
}

impl Seek for WholeRecords {
    fn seek(&mut self, to: SeekFrom) -> io::Result<u64> {
        let end = self.committed + self.pending.len() as u64;
        let here = self.committed + self.cursor as u64;
        let target = match to {
            SeekFrom::Start(p) => Some(p),
            SeekFrom::End(d) => end.checked_add_signed(d),
            SeekFrom::Current(d) => here.checked_add_signed(d),
        };
        match target {
            Some(p) if (self.committed..=end).contains(&p) => {
                self.cursor = (p - self.committed) as usize;
                Ok(p)
            }
            _ => Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                "a seek outside the record being written",
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn on_disk(w: &WholeRecords) -> Vec<u8> {
        let mut f = w.file.try_clone().unwrap();
        f.seek(SeekFrom::Start(0)).unwrap();
        let mut out = Vec::new();
        std::io::Read::read_to_end(&mut f, &mut out).unwrap();
        out
    }

    #[test]
    fn nothing_reaches_the_file_before_a_flush_and_a_seek_back_lands_in_memory() {
        let mut w = WholeRecords::new(tempfile::tempfile().unwrap());
        w.write_all(b"head").unwrap();
        w.flush().unwrap();
        w.write_all(b"[len=????]data").unwrap();
        assert_eq!(on_disk(&w), b"head", "an open record stays in memory");
        assert_eq!(w.stream_position().unwrap(), 18);
        w.seek(SeekFrom::Start(9)).unwrap();
        w.write_all(b"0010").unwrap();
        w.seek(SeekFrom::End(0)).unwrap();
        w.write_all(b"!").unwrap();
        w.flush().unwrap();
        assert_eq!(on_disk(&w), b"head[len=0010]data!");
        assert!(
            w.seek(SeekFrom::Start(2)).is_err(),
            "the file's bytes are never rewritten"
        );
    }

    /// The bug: `run.mcap` killed mid-chunk ended in a chunk whose length was still the
    /// writer's placeholder (`u64::MAX`). Written through this file, the bytes on disk at any
    /// moment end at a record boundary.
    #[test]
    fn an_mcap_file_on_disk_always_ends_at_a_record_boundary() {
        let file = tempfile::tempfile().unwrap();
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Lz4))
            .create(WholeRecords::new(file.try_clone().unwrap()))
            .unwrap();
        let schema = writer.add_schema("s", "jsonschema", b"{}").unwrap();
        let channel = writer
            .add_channel(schema, "/t", "json", &Default::default())
            .unwrap();
        let read = |f: &File| {
            let mut f = f.try_clone().unwrap();
            f.seek(SeekFrom::Start(0)).unwrap();
            let mut out = Vec::new();
            std::io::Read::read_to_end(&mut f, &mut out).unwrap();
            out
        };
        for k in 0..200u32 {
            writer
                .write_to_known_channel(
                    &mcap::records::MessageHeader {
                        channel_id: channel,
                        sequence: k,
                        log_time: k as u64,
                        publish_time: k as u64,
                    },
                    format!("{{\"k\":{k}}}").as_bytes(),
                )
                .unwrap();
            if k % 50 == 49 {
                writer.flush().unwrap();
            }
            let bytes = read(&file);
            let (whole, _) = super::super::mcap_recover::whole_prefix(&bytes);
            assert_eq!(whole, bytes.len(), "after message {k}");
        }
    }
}
