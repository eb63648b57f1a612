use clap::Parser;

fn main() {
    // `softq plan ... | head`: end quietly when the reader closes the pipe, as other Unix
    // tools do, instead of panicking on the next print (Rust ignores SIGPIPE by default).
    // Results are committed by rename, so a stage cut off here leaves nothing half-written.
    #[cfg(unix)]
    // SAFETY: called first in main, before any thread exists; restores the default action.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    softq::tensor::keep_freed_memory();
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
