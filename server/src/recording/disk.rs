//! The recorder and the disk: free space, the room reserved for a run's closing manifest, a
//! short reason for an I/O error, and closing a run from what its folder holds (a failed run,
//! or one a crash interrupted).

use std::fs::File;
use std::io::Write;
use std::path::Path;

use super::accumulator::Accumulator;
use super::manifest::{Fnv1a, Manifest};
use crate::run_row::RunRow;

/// Space set aside when a run starts for its closing manifest, so a full disk cannot keep it
/// from being written [bytes].
const MANIFEST_RESERVE_BYTES: usize = 64 * 1024;

/// Free space for an unprivileged writer in the file system holding `dir` [bytes].
pub fn free_bytes(dir: &Path) -> Option<u64> {
    let s = nix::sys::statvfs::statvfs(dir).ok()?;
    Some(s.blocks_available() as u64 * s.fragment_size() as u64)
}

/// A short reason for an I/O error: "disk full" for ENOSPC (and quota), else the error.
pub(super) fn reason(e: &std::io::Error) -> String {
    match e.raw_os_error() {
        Some(code) if code == nix::errno::Errno::ENOSPC as i32 => "disk full".into(),
        Some(code) if code == nix::errno::Errno::EDQUOT as i32 => "disk quota exceeded".into(),
        _ => e.to_string(),
    }
}

/// Close a run from what its folder holds: cut `samples.csv` to its last whole row, and set
/// the manifest's rows, last sequence number, checksum and summary from the file.
pub(super) fn close_from_disk(dir: &Path, manifest: &mut Manifest) -> std::io::Result<()> {
    use std::io::{BufRead, BufReader};
    let path = dir.join("samples.csv");
    let file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(&path)?;
    let mut reader = BufReader::with_capacity(1 << 16, &file);
    let (mut whole, mut rows, mut hash) = (0u64, 0u64, Fnv1a::default());
    let mut last_row = Vec::new();
    let mut line = Vec::with_capacity(512);
    loop {
        line.clear();
        let n = reader.read_until(b'\n', &mut line)?;
        if n == 0 || line.last() != Some(&b'\n') {
            break;
        }
        if whole > 0 {
            rows += 1;
        }
        whole += n as u64;
        hash.update(&line);
        std::mem::swap(&mut last_row, &mut line);
    }
    // The summary from the whole rows, streamed.
    let mut acc: Option<Accumulator> = None;
    {
        use std::io::{Read, Seek};
        let mut f = &file;
        f.seek(std::io::SeekFrom::Start(0))?;
        let mut csv = csv::Reader::from_reader(BufReader::new(f.take(whole)));
        for r in csv.deserialize::<RunRow>().flatten() {
            acc.get_or_insert_with(|| Accumulator::starting_at(r.t))
                .add_row(&r);
        }
    }
    drop(reader);
    file.set_len(whole)?;
    file.sync_all()?;
    manifest.samples = rows;
    if let Some(seq) = std::str::from_utf8(&last_row)
        .ok()
        .and_then(|l| l.split(',').next())
        .and_then(|s| s.parse().ok())
    {
        manifest.last_seq = seq;
    }
    manifest.checksum_fnv1a64 = Some(hash.hex());
    manifest.summary = acc.map(|a| a.summary());
    Ok(())
}

/// Set aside room for the run's closing manifest (see [`MANIFEST_RESERVE_BYTES`]).
pub(super) fn reserve_room(dir: &Path) -> std::io::Result<()> {
    let mut f = File::create(dir.join("manifest.reserve"))?;
    f.write_all(&[0u8; MANIFEST_RESERVE_BYTES])?;
    f.sync_all()
}

/// Give the reserved room back, just before the closing manifest is written.
pub(super) fn release_room(dir: &Path) {
    let _ = std::fs::remove_file(dir.join("manifest.reserve"));
}
