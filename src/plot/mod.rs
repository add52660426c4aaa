//! Plots: PNG through plotters' bitmap backend, text through `ab_glyph` with the embedded
//! DejaVu Sans (no system fonts needed). Every plot is written atomically: drawn into a
//! temporary file next to the target, then renamed. Beside the PNGs, the coloured PLY files
//! a 3D viewer opens ([`cloud`]: the deviation cloud of a fit, the compensation preview), in
//! the colours of the plots ([`colour`]), and the scene of the page's 3D view ([`view`]).

pub mod cloud;
pub mod colour;
pub mod compensation;
pub mod fit;
pub mod lack_of_fit;
pub mod regions;
pub mod regression;
pub mod scene;
pub mod tie;
pub mod trade;
pub mod view;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::error::IoError;

/// Errors of plotting.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("the embedded DejaVu font could not be registered with plotters")]
    Font,
    #[error("{path}: drawing failed: {message}")]
    Draw { path: PathBuf, message: String },
    #[error(transparent)]
    Io(#[from] IoError),
}

/// The font family name every plot uses.
pub const FONT: &str = "sans-serif";

static REGISTERED: OnceLock<bool> = OnceLock::new();

/// Registers DejaVu Sans (normal, bold, oblique, italic) as [`FONT`] with plotters'
/// `ab_glyph` backend. `ab_glyph` draws no text without it (and a PNG comes out blank), so
/// call this before any drawing; it may be called any number of times, from any thread.
pub fn register_font() -> Result<(), PlotError> {
    let ok = *REGISTERED.get_or_init(|| {
        [
            (FontStyle::Normal, dejavu::sans::regular()),
            (FontStyle::Bold, dejavu::sans::bold()),
            (FontStyle::Oblique, dejavu::sans::oblique()),
            (FontStyle::Italic, dejavu::sans::oblique()),
        ]
        .into_iter()
        .all(|(style, bytes)| plotters::style::register_font(FONT, style, bytes).is_ok())
    });
    if ok {
        Ok(())
    } else {
        Err(PlotError::Font)
    }
}

/// A tick label: up to four significant digits, and no "-0" from rounding noise.
pub(crate) fn tick_label(v: f64) -> String {
    if v.abs() < 1e-9 {
        return "0".into();
    }
    let mag = v.abs().log10().floor() as i32;
    let decimals = (3 - mag).clamp(0, 10) as usize;
    let s = format!("{v:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// Draws a `size` (pixels) PNG with `draw` and writes it to `path` atomically.
pub fn write_png_atomic(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(&DrawingArea<BitMapBackend, plotters::coord::Shift>) -> Result<(), String>,
) -> Result<(), PlotError> {
    register_font()?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    // the encoder picks the format from the extension: keep ".png"
    let tmp = tempfile::Builder::new()
        .prefix(".warpfit-")
        .suffix(".png")
        .tempfile_in(dir)
        .map_err(|e| IoError::io(path, e))?;
    let drawn = {
        let root = BitMapBackend::new(tmp.path(), size).into_drawing_area();
        root.fill(&WHITE)
            .map_err(|e| e.to_string())
            .and_then(|_| draw(&root))
            .and_then(|_| root.present().map_err(|e| e.to_string()))
    };
    drawn.map_err(|message| PlotError::Draw {
        path: path.to_path_buf(),
        message,
    })?;
    crate::io::make_readable(tmp.as_file()).map_err(|e| IoError::io(path, e))?;
    tmp.persist(path).map_err(|e| IoError::io(path, e.error))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn font_registers_repeatedly_and_text_is_drawn() {
        for _ in 0..3 {
            register_font().unwrap();
        }
        let dir = tempfile::tempdir().unwrap();
        let blank = dir.path().join("blank.png");
        write_png_atomic(&blank, (200, 80), |_| Ok(())).unwrap();
        let text = dir.path().join("text.png");
        write_png_atomic(&text, (200, 80), |root| {
            root.draw_text(
                "warpfit 123",
                &(FONT, 30).into_font().color(&BLACK),
                (10, 20),
            )
            .map_err(|e| e.to_string())
        })
        .unwrap();
        let blank = std::fs::read(&blank).unwrap();
        let text = std::fs::read(&text).unwrap();
        assert_eq!(&text[1..4], b"PNG");
        // glyphs add pixels that do not compress away: without a font the two would match
        assert!(
            text.len() > blank.len() + 300,
            "text PNG {} bytes, blank {} bytes: no text drawn?",
            text.len(),
            blank.len()
        );
        // no temporary file is left behind
        let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(left.len(), 2);
    }
}
