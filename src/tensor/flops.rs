//! The FLOP counter of the products (a leaf of `tensor`: the products count, the pool
//! carries counts back from its threads, benchmarks read it).

use std::cell::Cell;

thread_local! {
    /// Floating-point operations (2·m·k·n per product) of the products this thread started.
    static FLOPS: Cell<u64> = const { Cell::new(0) };
}

/// The FLOPs of the products this thread has started so far, the work it handed to other
/// threads included (row splits are counted where the product starts; the pool's `join`
/// brings its sides' counts back): the difference across a computation is its products'
/// arithmetic, whatever the thread count and whatever other threads run meanwhile.
pub fn so_far() -> u64 {
    FLOPS.with(Cell::get)
}

/// Adds `n` FLOPs to this thread's count.
pub(crate) fn add(n: u64) {
    FLOPS.with(|f| f.set(f.get() + n));
}

/// Removes and returns the FLOPs this thread counted since `before` (a [`so_far`]).
pub(crate) fn take_since(before: u64) -> u64 {
    FLOPS.with(|f| f.replace(before) - before)
}
