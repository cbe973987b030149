//! Log and report lines of the long-running processes (`modrob bus`, `modrob control`,
//! `modrob sim`) that never panic on a closed stdout or stderr: [`outln!`] and [`errln!`] (also
//! used by the CLI, which re-exports them).

/// Writes one line to stdout; a closed stdout (broken pipe) or any other write error is ignored,
/// so a long-running process (`bus`, `control`, `sim`) keeps doing its job and ends as it would
/// have, instead of panicking, when the reader of its output goes away. Use through [`outln!`].
pub fn stdout_line(args: std::fmt::Arguments<'_>) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    let _ = out.write_fmt(args).and_then(|()| out.write_all(b"\n"));
    let _ = out.flush();
}

/// Writes one line to stderr, ignoring a closed stderr (`modrob bus 2>&1 | head`) like
/// [`stdout_line`] does for stdout. Use through [`errln!`].
pub fn stderr_line(args: std::fmt::Arguments<'_>) {
    use std::io::Write;
    let mut err = std::io::stderr().lock();
    let _ = err.write_fmt(args).and_then(|()| err.write_all(b"\n"));
}

/// `eprintln!` that never panics on a closed stderr (see [`stderr_line`]): the long-running
/// processes report through it, so the reader of their log going away cannot stop them half-way.
#[macro_export]
macro_rules! errln {
    ($($t:tt)*) => {
        $crate::output::stderr_line(format_args!($($t)*))
    };
}

/// `println!` that never panics on a closed stdout (see [`stdout_line`]).
#[macro_export]
macro_rules! outln {
    ($($t:tt)*) => {
        $crate::output::stdout_line(format_args!($($t)*))
    };
}
