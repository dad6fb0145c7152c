//! `huginn`: parse the command line, set up logging, hand over to the library.

use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = huginn::Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("HUGINN_LOG").unwrap_or_else(|_| "warn,ort=warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    if !huginn_mine::keep_freed_memory() {
        // Mining still works; its image pyramids' pages go back to the kernel and fault in again.
        tracing::debug!("the allocator did not take keep_freed_memory's settings (not glibc?)");
    }
    match huginn::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("huginn: {}", huginn_service::error_line(&*e));
            std::process::ExitCode::FAILURE
        }
    }
}
