//! Reading a scan of any supported format: the extension decides (`.ply`, `.e57`, `.xyz`,
//! `.txt`, `.csv`, `.asc`, any case); a file with another extension is recognised by its
//! first bytes (`ply` magic, the `ASTM-E57` signature, or text). Points are in mm in the
//! scanner's frame.

use std::io::Read;
use std::path::Path;

use crate::error::IoError;
use crate::geometry::Point3;

/// A scan file format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScanFormat {
    Ply,
    Xyz,
    E57,
}

impl ScanFormat {
    pub fn name(self) -> &'static str {
        match self {
            ScanFormat::Ply => "PLY",
            ScanFormat::Xyz => "XYZ text",
            ScanFormat::E57 => "E57",
        }
    }
}

/// The lower-case extension of `path`, if any.
pub(crate) fn extension(path: &Path) -> Option<String> {
    path.extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
}

/// The format of a scan file: by extension, else by content.
pub fn scan_format(path: &Path) -> Result<ScanFormat, IoError> {
    match extension(path).as_deref() {
        Some("ply") => return Ok(ScanFormat::Ply),
        Some("e57") => return Ok(ScanFormat::E57),
        Some("xyz" | "txt" | "csv" | "asc") => return Ok(ScanFormat::Xyz),
        Some("stl") => {
            return Err(IoError::format(
                path,
                "an STL is a mesh, not a scan (scans: .ply, .e57, .xyz/.txt/.csv/.asc)",
            ))
        }
        _ => {}
    }
    let mut head = Vec::with_capacity(512);
    std::fs::File::open(path)
        .and_then(|f| f.take(512).read_to_end(&mut head))
        .map_err(|e| IoError::io(path, e))?;
    if head.starts_with(b"ply\n") || head.starts_with(b"ply\r\n") {
        Ok(ScanFormat::Ply)
    } else if head.starts_with(b"ASTM-E57") {
        Ok(ScanFormat::E57)
    } else if !head.is_empty()
        && std::str::from_utf8(&head).is_ok_and(|t| {
            t.chars()
                .all(|c| !c.is_control() || c == '\n' || c == '\r' || c == '\t')
        })
    {
        Ok(ScanFormat::Xyz)
    } else {
        Err(IoError::format(
            path,
            "unknown scan format: the extension is not .ply, .e57, .xyz, .txt, .csv or .asc and the content is none of these",
        ))
    }
}

/// Reads a scan (PLY, E57 or XYZ text), validated: at least one point, all finite.
pub fn read_scan(path: &Path) -> Result<Vec<Point3>, IoError> {
    match scan_format(path)? {
        ScanFormat::Ply => super::ply::read_ply(path),
        ScanFormat::Xyz => super::xyz::read_xyz(path),
        ScanFormat::E57 => super::e57::read_e57(path),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_extensions_are_sniffed() {
        let dir = tempfile::tempdir().unwrap();
        let text = dir.path().join("scan.pts");
        std::fs::write(&text, "1 2 3\n4 5 6\n").unwrap();
        assert_eq!(scan_format(&text).unwrap(), ScanFormat::Xyz);
        assert_eq!(read_scan(&text).unwrap().len(), 2);
        let ply = dir.path().join("scan.bin");
        super::super::ply::write_ply(&ply, &[Point3::new(1.0, 2.0, 3.0)], true).unwrap();
        assert_eq!(scan_format(&ply).unwrap(), ScanFormat::Ply);
        let junk = dir.path().join("scan.dat");
        std::fs::write(&junk, [0u8, 1, 2, 3, 200]).unwrap();
        let e = scan_format(&junk).unwrap_err().to_string();
        assert!(
            e.contains("scan.dat") && e.contains("unknown scan format"),
            "{e}"
        );
        let upper = dir.path().join("SCAN.PLY");
        assert_eq!(scan_format(&upper).unwrap(), ScanFormat::Ply);
        let stl = dir.path().join("part.stl");
        assert!(scan_format(&stl).unwrap_err().to_string().contains("mesh"));
    }
}
