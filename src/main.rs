use clap::Parser;

fn main() {
    let cli = softq::cli::Cli::parse();
    if let Err(e) = softq::cli::execute(&cli) {
        eprintln!("error: {}", e.chain());
        std::process::exit(e.exit_code());
    }
}
