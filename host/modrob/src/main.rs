//! `modrob` — the command-line entry point. All logic lives in the `host` library.

fn main() -> std::process::ExitCode {
    host::cli::main()
}
