//! A bounded, lock-free broadcast ring: one writer that never waits, any number of readers.
//!
//! The writer overwrites the oldest slot; each reader keeps its own cursor, so a reader that
//! falls behind loses the samples that were overwritten and is told how many. Every slot is a
//! sequence lock over plain `AtomicU64` words (no `unsafe`): the writer marks the slot odd,
//! stores the words, marks it with the sample's sequence number; a reader that sees the stamp
//! change while it copied retries or skips ahead. The ring also serves as the latest-value
//! buffer ([`RingReader::latest`]).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering, fence};

/// A plain record that can be stored as a fixed number of 64-bit words.
pub trait Record: Copy + Default {
    /// How many words one record takes.
    const WORDS: usize;
    /// Write the record into `words` (exactly `WORDS` long).
    fn encode(&self, words: &mut [u64]);
    /// Read a record back from `words`.
    fn decode(words: &[u64]) -> Self;
}

/// A value alone on its cache lines (128 bytes: two 64-byte lines, as the adjacent-line
/// prefetcher of x86 fetches them in pairs), so that readers polling it do not take the
/// writer's neighbouring fields with it.
#[repr(align(128))]
#[derive(Default)]
struct CachePadded<T>(T);

impl<T> std::ops::Deref for CachePadded<T> {
    type Target = T;
    fn deref(&self) -> &T {
        &self.0
    }
}

struct Shared {
    capacity: u64,
    words_per_slot: usize,
    /// Per slot: 0 = never written, 2·(n+1) = holds record n, odd = being written.
    stamps: Box<[AtomicU64]>,
    words: Box<[AtomicU64]>,
    /// Records published so far (the next record's sequence number). Every reader polls it
    /// and the writer stores it every cycle: on lines of its own.
    head: CachePadded<AtomicU64>,
}

impl Shared {
    /// Write every word once, so that the pages are there before the writer's first lap: the
    /// allocator hands out fresh zeroed pages that the kernel maps only on first touch, and a
    /// fault on the loop thread (one per page, a huge page zeroed at once) would land in a
    /// cycle. (Atomic stores, so that the compiler cannot drop them as writing zeros to zeros.)
    fn prefault(&self) {
        let words = std::hint::black_box(&self.words);
        for w in words.iter().chain(self.stamps.iter()) {
            w.store(0, Ordering::Relaxed);
        }
    }
}

/// Create a ring of `capacity` records (rounded up to at least 2).
pub fn broadcast_ring<T: Record>(capacity: usize) -> (RingWriter<T>, RingReader<T>) {
    let capacity = capacity.max(2);
    let shared = Arc::new(Shared {
        capacity: capacity as u64,
        words_per_slot: T::WORDS,
        stamps: (0..capacity).map(|_| AtomicU64::new(0)).collect(),
        words: (0..capacity * T::WORDS)
            .map(|_| AtomicU64::new(0))
            .collect(),
        head: CachePadded(AtomicU64::new(0)),
    });
    shared.prefault();
    let reader = RingReader {
        shared: shared.clone(),
        cursor: 0,
        lost: 0,
        scratch: vec![0; T::WORDS],
        _record: std::marker::PhantomData,
    };
    let writer = RingWriter {
        shared,
        next_seq: 0,
        scratch: vec![0; T::WORDS],
        _record: std::marker::PhantomData,
    };
    (writer, reader)
}

/// The single writer. `push` never blocks and never allocates.
pub struct RingWriter<T: Record> {
    shared: Arc<Shared>,
    /// The writer's own copy of `head`, so that publishing never loads the line readers poll.
    next_seq: u64,
    scratch: Vec<u64>,
    _record: std::marker::PhantomData<T>,
}

impl<T: Record> RingWriter<T> {
    /// Publish `record`; returns its sequence number.
    pub fn push(&mut self, record: &T) -> u64 {
        let s = &*self.shared;
        let seq = self.next_seq;
        self.next_seq += 1;
        let slot = (seq % s.capacity) as usize;
        record.encode(&mut self.scratch);
        let stamp = &s.stamps[slot];
        stamp.store(2 * seq + 1, Ordering::Relaxed);
        fence(Ordering::Release);
        let base = slot * s.words_per_slot;
        for (k, w) in self.scratch.iter().enumerate() {
            s.words[base + k].store(*w, Ordering::Relaxed);
        }
        stamp.store(2 * (seq + 1), Ordering::Release);
        s.head.store(seq + 1, Ordering::Release);
        seq
    }

    /// A new reader that starts at the next record to be published.
    pub fn subscribe(&self) -> RingReader<T> {
        RingReader {
            shared: self.shared.clone(),
            cursor: self.shared.head.load(Ordering::Acquire),
            lost: 0,
            scratch: vec![0; T::WORDS],
            _record: std::marker::PhantomData,
        }
    }
}

/// What [`RingReader::next`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReadOutcome {
    /// A record was copied out.
    Record,
    /// Nothing new yet.
    Empty,
}

/// One consumer's view of the ring, with its own cursor. Cloning gives an independent reader
/// at the same position.
pub struct RingReader<T: Record> {
    shared: Arc<Shared>,
    cursor: u64,
    lost: u64,
    scratch: Vec<u64>,
    _record: std::marker::PhantomData<T>,
}

impl<T: Record> Clone for RingReader<T> {
    fn clone(&self) -> Self {
        Self {
            shared: self.shared.clone(),
            cursor: self.cursor,
            lost: self.lost,
            scratch: vec![0; T::WORDS],
            _record: std::marker::PhantomData,
        }
    }
}

impl<T: Record> RingReader<T> {
    /// Copy record `seq` out if its slot still holds it and it was read without a concurrent
    /// write; `Err(true)` if it was overwritten, `Err(false)` if it was being written.
    fn read_slot(&mut self, seq: u64) -> Result<T, bool> {
        let s = &*self.shared;
        let slot = (seq % s.capacity) as usize;
        let expected = 2 * (seq + 1);
        let stamp = &s.stamps[slot];
        let before = stamp.load(Ordering::Acquire);
        if before != expected {
            return Err(before > expected);
        }
        let base = slot * s.words_per_slot;
        for (k, w) in self.scratch.iter_mut().enumerate() {
            *w = s.words[base + k].load(Ordering::Relaxed);
        }
        fence(Ordering::Acquire);
        let after = stamp.load(Ordering::Relaxed);
        if after != expected {
            return Err(true);
        }
        Ok(T::decode(&self.scratch))
    }

    /// The next record in order into `out`. Records overwritten before this reader got to them
    /// are skipped and counted in [`lost`](Self::lost).
    pub fn next(&mut self, out: &mut T) -> ReadOutcome {
        loop {
            let head = self.shared.head.load(Ordering::Acquire);
            if self.cursor >= head {
                return ReadOutcome::Empty;
            }
            let capacity = self.shared.capacity;
            if head - self.cursor > capacity {
                let oldest = head - capacity;
                self.lost += oldest - self.cursor;
                self.cursor = oldest;
            }
            match self.read_slot(self.cursor) {
                Ok(record) => {
                    *out = record;
                    self.cursor += 1;
                    return ReadOutcome::Record;
                }
                // Overwritten while we looked: the writer lapped us; skip to what survives.
                Err(true) => {
                    let head = self.shared.head.load(Ordering::Acquire);
                    // Leave a little room so the writer does not lap us again at once.
                    let oldest = head.saturating_sub(capacity) + (capacity / 8).max(1);
                    let target = oldest.min(head);
                    if target > self.cursor {
                        self.lost += target - self.cursor;
                        self.cursor = target;
                    } else {
                        self.lost += 1;
                        self.cursor += 1;
                    }
                }
                // Published head but the slot is still being written: cannot happen (the head
                // moves after the stamp), but stay correct if it does.
                Err(false) => return ReadOutcome::Empty,
            }
        }
    }

    /// Up to `max` records appended to `out` (which the caller reuses); returns how many.
    pub fn drain_into(&mut self, out: &mut Vec<T>, max: usize) -> usize {
        let mut record = T::default();
        let mut n = 0;
        while n < max && self.next(&mut record) == ReadOutcome::Record {
            out.push(record);
            n += 1;
        }
        n
    }

    /// The most recent record, if any has been published (does not move the cursor).
    pub fn latest(&mut self) -> Option<T> {
        for _ in 0..16 {
            let head = self.shared.head.load(Ordering::Acquire);
            if head == 0 {
                return None;
            }
            if let Ok(record) = self.read_slot(head - 1) {
                return Some(record);
            }
        }
        None
    }

    /// Records this reader lost because it fell behind.
    pub fn lost(&self) -> u64 {
        self.lost
    }

    /// Records published so far by the writer.
    pub fn published(&self) -> u64 {
        self.shared.head.load(Ordering::Acquire)
    }

    /// Records waiting for this reader (at most the capacity).
    pub fn pending(&self) -> u64 {
        (self.published() - self.cursor.min(self.published())).min(self.shared.capacity)
    }

    /// Skip everything published so far: the next read returns only newer records.
    pub fn skip_to_latest(&mut self) {
        self.cursor = self.published();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Clone, Copy, Default, PartialEq)]
    struct Pair {
        seq: u64,
        check: u64,
    }

    impl Record for Pair {
        const WORDS: usize = 2;
        fn encode(&self, words: &mut [u64]) {
            words[0] = self.seq;
            words[1] = self.check;
        }
        fn decode(words: &[u64]) -> Self {
            Self {
                seq: words[0],
                check: words[1],
            }
        }
    }

    fn pair(seq: u64) -> Pair {
        Pair {
            seq,
            check: seq.wrapping_mul(0x9E37_79B9_7F4A_7C15),
        }
    }

    #[test]
    fn reads_in_order_and_then_empty() {
        let (mut w, mut r) = broadcast_ring::<Pair>(8);
        for i in 0..5 {
            assert_eq!(w.push(&pair(i)), i);
        }
        let mut out = Pair::default();
        for i in 0..5 {
            assert_eq!(r.next(&mut out), ReadOutcome::Record);
            assert_eq!(out, pair(i));
        }
        assert_eq!(r.next(&mut out), ReadOutcome::Empty);
        assert_eq!(r.lost(), 0);
        assert_eq!(r.latest(), Some(pair(4)));
    }

    #[test]
    fn a_reader_that_falls_behind_counts_what_it_lost() {
        let (mut w, mut r) = broadcast_ring::<Pair>(8);
        for i in 0..20 {
            w.push(&pair(i));
        }
        let mut seen = Vec::new();
        let mut out = Pair::default();
        while r.next(&mut out) == ReadOutcome::Record {
            seen.push(out.seq);
        }
        assert_eq!(seen, (12..20).collect::<Vec<_>>());
        assert_eq!(r.lost(), 12);
        assert_eq!(seen.len() as u64 + r.lost(), 20);
    }

    #[test]
    fn readers_are_independent() {
        let (mut w, mut a) = broadcast_ring::<Pair>(16);
        let mut b = a.clone();
        let late = w.subscribe();
        w.push(&pair(0));
        let mut out = Pair::default();
        assert_eq!(a.next(&mut out), ReadOutcome::Record);
        assert_eq!(a.next(&mut out), ReadOutcome::Empty);
        assert_eq!(b.next(&mut out), ReadOutcome::Record);
        let mut late = late;
        assert_eq!(late.next(&mut out), ReadOutcome::Record);
        assert_eq!(out, pair(0));
    }

    /// A writer racing readers on other threads: every record a reader returns is whole (its
    /// check word matches), in increasing order, and read + lost accounts for every record.
    #[test]
    fn concurrent_readers_never_see_torn_records() {
        let (mut w, r) = broadcast_ring::<Pair>(64);
        let total = 200_000u64;
        let readers: Vec<_> = (0..2)
            .map(|_| {
                let mut r = r.clone();
                std::thread::spawn(move || {
                    let mut out = Pair::default();
                    let mut last = None;
                    let mut read = 0u64;
                    loop {
                        match r.next(&mut out) {
                            ReadOutcome::Record => {
                                assert_eq!(out, pair(out.seq), "torn record");
                                if let Some(l) = last {
                                    assert!(out.seq > l);
                                }
                                last = Some(out.seq);
                                read += 1;
                            }
                            ReadOutcome::Empty => {
                                if r.published() == total && r.pending() == 0 {
                                    break;
                                }
                                std::hint::spin_loop();
                            }
                        }
                    }
                    (read, r.lost())
                })
            })
            .collect();
        for i in 0..total {
            w.push(&pair(i));
        }
        for h in readers {
            let (read, lost) = h.join().unwrap();
            assert_eq!(read + lost, total);
        }
    }
}
