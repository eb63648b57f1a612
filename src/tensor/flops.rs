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

// ---- the products' time by shape (benchmarks only) ----------------------------------------

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

/// One product shape: how its operands are laid out (`nn`: A·B, `tn`: Aᵀ·B, `nt`: A·Bᵀ)
/// and C (m×n) = A (m×k) · B (k×n).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize)]
pub struct Shape {
    pub layout: &'static str,
    pub m: usize,
    pub k: usize,
    pub n: usize,
}

/// What the products of one shape cost while the profile was on.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct ShapeTime {
    pub calls: u64,
    /// Wall time from the product's start to its end on the thread that started it (a
    /// product split over threads counts once, its wall time).
    pub seconds: f64,
}

static PROFILING: AtomicBool = AtomicBool::new(false);
static PROFILE: Mutex<BTreeMap<Shape, ShapeTime>> = Mutex::new(BTreeMap::new());

/// Starts timing every product by shape (cleared first), or stops it. Off by default: a
/// product then costs one relaxed load more.
pub fn profile_products(on: bool) {
    if on {
        PROFILE.lock().expect("product profile").clear();
    }
    PROFILING.store(on, Ordering::Relaxed);
}

/// Whether products are being timed.
pub(crate) fn profiling() -> bool {
    PROFILING.load(Ordering::Relaxed)
}

/// Adds one product's wall time to its shape's.
pub(crate) fn record(shape: Shape, seconds: f64) {
    let mut profile = PROFILE.lock().expect("product profile");
    let t = profile.entry(shape).or_default();
    t.calls += 1;
    t.seconds += seconds;
}

/// The time by shape since [`profile_products`]`(true)`, in shape order.
pub fn product_profile() -> Vec<(Shape, ShapeTime)> {
    let profile = PROFILE.lock().expect("product profile");
    profile.iter().map(|(s, t)| (*s, *t)).collect()
}
