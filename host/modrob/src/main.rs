//! `modrob` — the command-line entry point. All logic lives in the `modrob` library's `cli`
//! and in the host crates below it.

fn main() -> std::process::ExitCode {
    modrob::cli::main()
}
