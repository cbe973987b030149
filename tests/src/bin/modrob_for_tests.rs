//! The `modrob` command line, built inside the `tests` package so integration tests can run it
//! (`env!("CARGO_BIN_EXE_modrob_for_tests")`) without a separate `cargo build -p modrob`.

fn main() -> std::process::ExitCode {
    modrob::cli::main()
}
