//! The commands' standard output through a checked writer: `println!` panics when the reader
//! has gone (`warpfit info … | head -1`), so the commands write with [`outln!`], which hands
//! a closed pipe back as [`StdoutClosed`] (the command stops there and `main` exits quietly
//! with success, as `head` asked for no more) and any other write error as an error naming
//! standard output.

use std::io::{ErrorKind, Write};

/// The reader of standard output has closed it: not a failure, the command stops quietly.
#[derive(Debug, thiserror::Error)]
#[error("standard output closed by its reader")]
pub struct StdoutClosed;

/// Writes `args` and a newline to standard output.
pub fn write_line(args: std::fmt::Arguments) -> anyhow::Result<()> {
    write_to(&mut std::io::stdout().lock(), args, true)
}

/// Writes `args` to standard output, no newline added.
pub fn write(args: std::fmt::Arguments) -> anyhow::Result<()> {
    write_to(&mut std::io::stdout().lock(), args, false)
}

fn write_to(out: &mut impl Write, args: std::fmt::Arguments, newline: bool) -> anyhow::Result<()> {
    let written = out
        .write_fmt(args)
        .and_then(|()| {
            if newline {
                out.write_all(b"\n")
            } else {
                Ok(())
            }
        })
        .and_then(|()| out.flush());
    match written {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == ErrorKind::BrokenPipe => Err(StdoutClosed.into()),
        Err(e) => Err(anyhow::Error::new(e).context("writing to standard output")),
    }
}

/// Whether an error is (or was caused by) [`StdoutClosed`].
pub fn is_stdout_closed(e: &anyhow::Error) -> bool {
    e.chain().any(|c| c.is::<StdoutClosed>())
}

/// `println!` for the commands: a line on standard output, `?` on failure (see the module).
macro_rules! outln {
    () => {
        $crate::cli::out::write_line(format_args!(""))?
    };
    ($($arg:tt)*) => {
        $crate::cli::out::write_line(format_args!($($arg)*))?
    };
}

/// `print!` for the commands (see [`outln!`]).
macro_rules! out {
    ($($arg:tt)*) => {
        $crate::cli::out::write(format_args!($($arg)*))?
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A writer whose reader has gone, or that fails otherwise.
    struct Failing(ErrorKind);
    impl Write for Failing {
        fn write(&mut self, _: &[u8]) -> std::io::Result<usize> {
            Err(std::io::Error::from(self.0))
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn a_closed_pipe_is_told_apart_from_other_write_errors() {
        let closed =
            write_to(&mut Failing(ErrorKind::BrokenPipe), format_args!("x"), true).unwrap_err();
        assert!(is_stdout_closed(&closed));
        assert!(is_stdout_closed(&closed.context("info")));
        let full = write_to(
            &mut Failing(ErrorKind::StorageFull),
            format_args!("x"),
            true,
        )
        .unwrap_err();
        assert!(!is_stdout_closed(&full));
        assert!(format!("{full:#}").starts_with("writing to standard output"));
        let mut buf = Vec::new();
        write_to(&mut buf, format_args!("a {}", 1), true).unwrap();
        write_to(&mut buf, format_args!("b"), false).unwrap();
        assert_eq!(buf, b"a 1\nb");
    }
}
