//! # trident-alloc-count
//!
//! [`Counting`]: the system allocator, counting every call (alloc, dealloc, realloc) per
//! thread, for the tests that show a control cycle neither allocates nor frees. Per thread, so
//! tests running in parallel (and other threads of the test, such as a bus's TX/RX thread) do
//! not show in each other's counts.
//!
//! A test binary installs it and counts around the code under test:
//! ```
//! use trident_alloc_count::{Counting, calls};
//!
//! #[global_allocator]
//! static GLOBAL: Counting = Counting;
//!
//! let before = calls();
//! drop(std::hint::black_box(vec![0u8; 16]));
//! assert_eq!(calls() - before, 2); // one alloc, one dealloc
//! ```

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

thread_local! {
    static CALLS: Cell<u64> = const { Cell::new(0) };
}

/// The system allocator, counting its calls on the calling thread.
pub struct Counting;

#[allow(unsafe_code)]
// SAFETY: every call is forwarded unchanged to the system allocator.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        CALLS.with(|c| c.set(c.get() + 1));
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        CALLS.with(|c| c.set(c.get() + 1));
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        CALLS.with(|c| c.set(c.get() + 1));
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Allocator calls made on this thread so far.
pub fn calls() -> u64 {
    CALLS.with(|c| c.get())
}
