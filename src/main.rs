use clap::Parser;

fn main() {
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
