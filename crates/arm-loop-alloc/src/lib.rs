//! The counting global allocator of the arm services.
//!
//! It forwards everything to `stats_alloc`'s instrumented system allocator (the process-wide
//! counts) and also counts the allocations made on threads marked as loop threads
//! ([`mark_loop_thread`]). Helper threads allocate too: the CSV writer, and the driver's peer
//! watch listing nodes in the safe state. A process-wide count blamed those on the control
//! cycle. Written by hand because `stats_alloc` has no per-thread split. It is its own crate
//! because the workspace forbids `unsafe` everywhere else.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

pub use stats_alloc::{StatsAlloc, INSTRUMENTED_SYSTEM};

thread_local! {
    /// `const` and without a destructor, so reading it from the allocator neither allocates
    /// nor fails while a thread exits.
    static ON_LOOP_THREAD: Cell<bool> = const { Cell::new(false) };
}

/// Allocations and reallocations made on loop threads so far.
static LOOP_THREAD_ALLOCS: AtomicU64 = AtomicU64::new(0);

/// Marks the calling thread as a loop thread: its allocations count in
/// [`loop_thread_allocations`] from now on.
pub fn mark_loop_thread() {
    ON_LOOP_THREAD.with(|c| c.set(true));
}

/// Allocations and reallocations made on loop threads since the process started (0 unless
/// [`LoopCounting`] is the global allocator).
pub fn loop_thread_allocations() -> u64 {
    LOOP_THREAD_ALLOCS.load(Ordering::Relaxed)
}

/// Allocations of all threads since the process started (0 unless [`LoopCounting`] or
/// `INSTRUMENTED_SYSTEM` is the global allocator).
pub fn process_allocations() -> u64 {
    INSTRUMENTED_SYSTEM.stats().allocations as u64
}

/// The global allocator: `INSTRUMENTED_SYSTEM` plus the loop-thread count.
#[derive(Debug)]
pub struct LoopCounting {
    inner: &'static StatsAlloc<System>,
}

impl LoopCounting {
    /// The allocator to install with `#[global_allocator]`.
    pub const fn new() -> Self {
        Self {
            inner: &INSTRUMENTED_SYSTEM,
        }
    }

    fn note(&self) {
        if ON_LOOP_THREAD.try_with(Cell::get).unwrap_or(false) {
            LOOP_THREAD_ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
    }
}

impl Default for LoopCounting {
    fn default() -> Self {
        Self::new()
    }
}

// SAFETY: every method forwards its arguments unchanged to the instrumented system
// allocator, so the caller's guarantees are passed on as they are; `note` only touches an
// atomic and a const thread-local, and neither allocates.
unsafe impl GlobalAlloc for LoopCounting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        self.note();
        // SAFETY: forwarded unchanged (see the impl).
        unsafe { self.inner.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        self.note();
        // SAFETY: forwarded unchanged (see the impl).
        unsafe { self.inner.alloc_zeroed(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        self.note();
        // SAFETY: forwarded unchanged (see the impl).
        unsafe { self.inner.realloc(ptr, layout, new_size) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded unchanged (see the impl).
        unsafe { self.inner.dealloc(ptr, layout) }
    }
}
