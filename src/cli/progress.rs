//! The library's [`Progress`] drawn as an indicatif bar on the terminal.

use indicatif::ProgressBar;
use warpfit::progress::Progress;

/// An indicatif bar that the library advances.
pub struct Bar(pub ProgressBar);

impl Progress for Bar {
    fn set_length(&self, len: u64) {
        self.0.set_length(len);
    }
    fn inc(&self, delta: u64) {
        self.0.inc(delta);
    }
}
