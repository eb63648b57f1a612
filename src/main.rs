use clap::Parser;

fn main() {
    keep_freed_memory();
    let cli = softq::cli::Cli::parse();
    let result = softq::cli::execute(&cli);
    if std::env::var_os("SOFTQ_FAULT_AT").is_some() {
        // The fault-injection test sizes its kill points by this count.
        eprintln!(
            "fault points passed: {}",
            softq::artifact::fault_points_passed()
        );
    }
    if let Err(e) = result {
        eprintln!("error: {}", e.chain());
        std::process::exit(e.exit_code());
    }
}

/// Keeps the NN core's large buffers in the process instead of returning them to the kernel
/// after every use. The layers allocate their activations and gradients per update (several MB
/// each at batch 4096); with glibc's defaults each comes from a fresh mapping or a re-grown
/// heap, and `softq bench sac` counted 7136 minor page faults per update at batch 4096 (the
/// kernel zeroing 28 MB of pages, about 6 % of the update). With buffers up to 32 MB served
/// from the heap and the heap never trimmed below 1 GiB of free space it counted 64. Only
/// where memory comes from changes, never a value.
fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        extern "C" {
            fn mallopt(param: i32, value: i32) -> i32;
        }
        const M_TRIM_THRESHOLD: i32 = -1;
        const M_MMAP_THRESHOLD: i32 = -3;
        // SAFETY: mallopt only sets glibc allocator parameters; it is called before any
        // thread starts, as glibc's manual asks.
        unsafe {
            mallopt(M_MMAP_THRESHOLD, 32 << 20);
            mallopt(M_TRIM_THRESHOLD, 1 << 30);
        }
    }
}
