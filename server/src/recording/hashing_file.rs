//! The file under a run's CSV writer: every byte hashed on its way to disk, and nothing
//! written once the run is abandoned.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use super::manifest::Fnv1a;

/// The file under the CSV writer: every byte written is hashed on its way to disk. Once
/// abandoned (after a failed write) it discards everything, so no buffered bytes reach the
/// file later, after its end was cut to the last whole row.
pub(super) struct HashingFile {
    file: Option<BufWriter<File>>,
    hash: Fnv1a,
    /// Set when the run is abandoned; shared with the open run (the CSV writer owns this).
    abandoned: Arc<AtomicBool>,
}

impl HashingFile {
    /// Write to `file`, hashing; write nothing once `abandoned` is set.
    pub(super) fn new(file: File, abandoned: Arc<AtomicBool>) -> Self {
        Self {
            file: Some(BufWriter::with_capacity(1 << 16, file)),
            hash: Fnv1a::default(),
            abandoned,
        }
    }

    /// The hash of every byte written so far.
    pub(super) fn hash(&self) -> &Fnv1a {
        &self.hash
    }

    /// The file itself (to sync it).
    pub(super) fn file(&self) -> std::io::Result<&File> {
        self.file
            .as_ref()
            .map(BufWriter::get_ref)
            .ok_or_else(|| std::io::Error::other("the run's file was abandoned"))
    }

    /// After abandonment: drop the buffered bytes and the file, without writing them.
    fn discard_if_abandoned(&mut self) -> bool {
        if self.abandoned.load(Ordering::Relaxed) {
            if let Some(w) = self.file.take() {
                let _ = w.into_parts();
            }
            return true;
        }
        false
    }
}

impl Write for HashingFile {
    fn write(&mut self, bytes: &[u8]) -> std::io::Result<usize> {
        if self.discard_if_abandoned() {
            return Ok(bytes.len());
        }
        let Some(file) = self.file.as_mut() else {
            return Ok(bytes.len());
        };
        let n = file.write(bytes)?;
        self.hash.update(&bytes[..n]);
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        if self.discard_if_abandoned() {
            return Ok(());
        }
        self.file.as_mut().map_or(Ok(()), Write::flush)
    }
}

impl Drop for HashingFile {
    fn drop(&mut self) {
        self.discard_if_abandoned();
    }
}
