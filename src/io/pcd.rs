//! PCD point clouds (the Point Cloud Library's format, also ROS's): `DATA ascii`, `binary`
//! and `binary_compressed` (LZF, fields stored one after the other), headers of VERSION
//! .5, .6 and .7.
//!
//! The header names the fields (`FIELDS`, or the old `COLUMNS`) with their byte `SIZE`,
//! `TYPE` (`F` float, `I` signed, `U` unsigned integer) and `COUNT`, in any order; `x`, `y`
//! and `z` are found by name, every other field is skipped. An organized cloud (`WIDTH` ×
//! `HEIGHT`, e.g. a depth camera's 640 × 480) marks pixels without a point by NaN: a record
//! with a NaN or infinite `x`, `y` or `z`, or a NaN normal (`normal_x/y/z`), is dropped and
//! counted. The `VIEWPOINT tx ty tz qw qx qy qz` (the sensor's pose) is applied,
//! `p = R(q) · p_file + t`, so the points come out in the sensor's world frame.
//!
//! PCD has no unit; PCL writes metres by convention. The reader returns the file's numbers
//! (the scan layer scales them by `--scan-units`, mm by default).
//!
//! Our own reader rather than `pcd-rs` 0.13: that crate reads every file of the corpus, but
//! it panics on a compressed file whose `POINTS` exceed its data and allocates whatever the
//! compressed header claims; here every size is checked against the file before use.

use crate::geometry::{Point3, Vector3};

/// What a PCD file holds, in the file's units.
#[derive(Clone, Debug)]
pub struct PcdCloud {
    /// The valid points, in file order, with the viewpoint applied.
    pub points: Vec<Point3>,
    /// Records dropped for a NaN or infinite coordinate or a NaN normal.
    pub dropped_invalid: usize,
    /// `WIDTH` and `HEIGHT` of the header (HEIGHT > 1: an organized cloud).
    pub width: usize,
    pub height: usize,
    /// Odd but readable things (bytes after the data), one line each, without the path.
    pub warnings: Vec<String>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    F,
    I,
    U,
}

#[derive(Clone, Debug)]
struct Field {
    name: String,
    size: usize,
    kind: Kind,
    count: usize,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Data {
    Ascii,
    Binary,
    Compressed,
}

#[derive(Clone, Debug)]
struct Header {
    fields: Vec<Field>,
    width: usize,
    height: usize,
    points: usize,
    /// The viewpoint `(t, q = (w, x, y, z))`, unit quaternion.
    viewpoint: (Vector3, nalgebra::UnitQuaternion<f64>),
    data: Data,
    /// Byte offset of the data section.
    data_start: usize,
    /// 1-based line of the first data line (ASCII).
    data_line: usize,
}

/// Reads a PCD file held in memory (see the module doc); the error is the message.
pub fn parse_pcd(bytes: &[u8]) -> Result<PcdCloud, String> {
    if bytes.is_empty() {
        return Err("empty file (0 bytes), not a PCD point cloud".into());
    }
    let header = parse_header(bytes)?;
    let layout = Layout::new(&header)?;
    let body = &bytes[header.data_start..];
    let mut warnings = Vec::new();
    let records = match header.data {
        Data::Ascii => ascii_records(body, &header, &layout)?,
        Data::Binary => {
            let need = checked(header.points, layout.record_bytes)?;
            if body.len() < need {
                return Err(format!(
                    "binary PCD: the header promises {} points of {} bytes ({need} bytes), the data hold {} bytes",
                    header.points,
                    layout.record_bytes,
                    body.len()
                ));
            }
            if body.len() > need {
                warnings.push(format!(
                    "{} bytes after the {} points; ignored",
                    body.len() - need,
                    header.points
                ));
            }
            binary_records(&body[..need], &header, &layout, false)?
        }
        Data::Compressed => {
            let raw = decompress(body, &header, &layout)?;
            binary_records(&raw, &header, &layout, true)?
        }
    };
    let (points, dropped_invalid) = keep_valid(records, &header);
    if points.is_empty() {
        return Err(if header.points == 0 {
            "the PCD file holds no points (POINTS 0)".to_string()
        } else {
            format!(
                "the PCD file holds no valid points: all {} records are NaN",
                header.points
            )
        });
    }
    Ok(PcdCloud {
        points,
        dropped_invalid,
        width: header.width,
        height: header.height,
        warnings,
    })
}

fn checked(a: usize, b: usize) -> Result<usize, String> {
    a.checked_mul(b)
        .ok_or_else(|| format!("PCD header: {a} points of {b} bytes overflow"))
}

/// Where x, y, z and the normals sit in a record.
struct Layout {
    record_bytes: usize,
    /// Byte offset in a record (binary) and value index (ASCII) of each field's first value.
    offsets: Vec<(usize, usize)>,
    values_per_record: usize,
    xyz: [usize; 3],
    normals: Vec<usize>,
}

impl Layout {
    fn new(h: &Header) -> Result<Layout, String> {
        let mut offsets = Vec::with_capacity(h.fields.len());
        let (mut bytes, mut values) = (0usize, 0usize);
        for f in &h.fields {
            offsets.push((bytes, values));
            bytes = checked(f.size, f.count)?
                .checked_add(bytes)
                .ok_or("PCD header: record size overflows")?;
            values += f.count;
        }
        let find = |name: &str| h.fields.iter().position(|f| f.name == name);
        let mut xyz = [0; 3];
        for (a, name) in ["x", "y", "z"].iter().enumerate() {
            xyz[a] = find(name).ok_or_else(|| {
                let names: Vec<&str> = h.fields.iter().map(|f| f.name.as_str()).collect();
                format!(
                    "PCD header: no field '{name}' (FIELDS {}): not a point cloud with coordinates",
                    names.join(" ")
                )
            })?;
        }
        let normals = ["normal_x", "normal_y", "normal_z"]
            .iter()
            .filter_map(|n| find(n))
            .filter(|&i| h.fields[i].kind == Kind::F)
            .collect();
        Ok(Layout {
            record_bytes: bytes,
            offsets,
            values_per_record: values,
            xyz,
            normals,
        })
    }
}

fn parse_header(bytes: &[u8]) -> Result<Header, String> {
    let mut entries: std::collections::HashMap<String, (usize, Vec<String>)> =
        std::collections::HashMap::new();
    let mut pos = 0usize;
    let mut line = 0usize;
    loop {
        if pos >= bytes.len() || line > 1000 {
            return Err("PCD header: no 'DATA' line (not a PCD file, or a truncated one)".into());
        }
        let end = bytes[pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(bytes.len(), |e| pos + e);
        line += 1;
        let text = std::str::from_utf8(&bytes[pos..end])
            .map_err(|_| format!("PCD header, line {line}: not text"))?;
        pos = (end + 1).min(bytes.len());
        let content = text.split('#').next().unwrap_or("").trim();
        let mut tokens = content.split_ascii_whitespace();
        let Some(key) = tokens.next() else { continue };
        let key = key.to_ascii_uppercase();
        let values: Vec<String> = tokens.map(str::to_string).collect();
        let done = key == "DATA";
        entries.insert(key, (line, values));
        if done {
            break;
        }
    }
    header_from_entries(&entries, pos, line + 1)
}

type Entries = std::collections::HashMap<String, (usize, Vec<String>)>;

fn header_from_entries(e: &Entries, data_start: usize, data_line: usize) -> Result<Header, String> {
    let get = |k: &str| e.get(k).map(|(l, v)| (*l, v.as_slice()));
    if let Some((l, v)) = get("VERSION") {
        let ok = matches!(
            v.first().map(String::as_str),
            Some(".5" | "0.5" | ".6" | "0.6" | ".7" | "0.7")
        );
        if !ok {
            return Err(format!(
                "PCD header, line {l}: VERSION {} is not one of .5, .6, .7",
                v.join(" ")
            ));
        }
    }
    let (fl, names) = get("FIELDS")
        .or_else(|| get("COLUMNS"))
        .ok_or("PCD header: no FIELDS line")?;
    let n = names.len();
    if n == 0 {
        return Err(format!("PCD header, line {fl}: FIELDS names no field"));
    }
    let list = |k: &str, default: Option<usize>| -> Result<Vec<String>, String> {
        match get(k) {
            Some((l, v)) if v.len() != n => Err(format!(
                "PCD header, line {l}: {k} has {} entries for {n} fields",
                v.len()
            )),
            Some((_, v)) => Ok(v.to_vec()),
            None => match default {
                Some(d) => Ok(vec![d.to_string(); n]),
                None => Err(format!("PCD header: no {k} line")),
            },
        }
    };
    let sizes = list("SIZE", None)?;
    let types = list("TYPE", None)?;
    let counts = list("COUNT", Some(1))?;
    let mut fields = Vec::with_capacity(n);
    for i in 0..n {
        fields.push(field(&names[i], &sizes[i], &types[i], &counts[i])?);
    }
    let number = |k: &str| -> Result<Option<usize>, String> {
        match get(k) {
            None => Ok(None),
            Some((l, v)) => match v.first().map(|t| t.parse::<usize>()) {
                Some(Ok(x)) if v.len() == 1 => Ok(Some(x)),
                _ => Err(format!(
                    "PCD header, line {l}: {k} '{}' is not a count",
                    v.join(" ")
                )),
            },
        }
    };
    let (width, height, declared) = (number("WIDTH")?, number("HEIGHT")?, number("POINTS")?);
    let points = match (width, height, declared) {
        (Some(w), Some(h), Some(p)) if w.checked_mul(h) != Some(p) => {
            return Err(format!(
                "PCD header: POINTS {p} is not WIDTH × HEIGHT = {w} × {h}"
            ))
        }
        (_, _, Some(p)) => p,
        (Some(w), Some(h), None) => w
            .checked_mul(h)
            .ok_or("PCD header: WIDTH × HEIGHT overflows")?,
        _ => return Err("PCD header: no POINTS line (and no WIDTH and HEIGHT)".into()),
    };
    let (dl, data) = get("DATA").ok_or("PCD header: no DATA line")?;
    let data = match data.first().map(|s| s.to_ascii_lowercase()).as_deref() {
        Some("ascii") => Data::Ascii,
        Some("binary") => Data::Binary,
        Some("binary_compressed") => Data::Compressed,
        other => {
            return Err(format!(
                "PCD header, line {dl}: DATA '{}' is not ascii, binary or binary_compressed",
                other.unwrap_or("")
            ))
        }
    };
    Ok(Header {
        fields,
        width: width.unwrap_or(points),
        height: height.unwrap_or(1),
        points,
        viewpoint: viewpoint(get("VIEWPOINT"))?,
        data,
        data_start,
        data_line,
    })
}

fn field(name: &str, size: &str, kind: &str, count: &str) -> Result<Field, String> {
    let size: usize = size
        .parse()
        .map_err(|_| format!("PCD header: SIZE '{size}' of field '{name}' is not a number"))?;
    let kind = match kind {
        "F" | "f" => Kind::F,
        "I" | "i" => Kind::I,
        "U" | "u" => Kind::U,
        other => {
            return Err(format!(
                "PCD header: TYPE '{other}' of field '{name}' is not F, I or U"
            ))
        }
    };
    let ok = match kind {
        Kind::F => matches!(size, 4 | 8),
        _ => matches!(size, 1 | 2 | 4 | 8),
    };
    if !ok {
        return Err(format!(
            "PCD header: field '{name}' of TYPE {kind:?} cannot have SIZE {size}"
        ));
    }
    let count: usize = count
        .parse()
        .map_err(|_| format!("PCD header: COUNT '{count}' of field '{name}' is not a number"))?;
    // PCL reads COUNT 0 as 1
    Ok(Field {
        name: name.to_string(),
        size,
        kind,
        count: count.max(1),
    })
}

fn viewpoint(
    entry: Option<(usize, &[String])>,
) -> Result<(Vector3, nalgebra::UnitQuaternion<f64>), String> {
    let Some((l, v)) = entry else {
        return Ok((Vector3::zeros(), nalgebra::UnitQuaternion::identity()));
    };
    let nums: Vec<f64> = v.iter().filter_map(|t| t.parse::<f64>().ok()).collect();
    if nums.len() != 7 || v.len() != 7 || !nums.iter().all(|x| x.is_finite()) {
        return Err(format!(
            "PCD header, line {l}: VIEWPOINT '{}' is not 7 numbers (tx ty tz qw qx qy qz)",
            v.join(" ")
        ));
    }
    let q = nalgebra::Quaternion::new(nums[3], nums[4], nums[5], nums[6]);
    // the numbers are finite, so is the norm
    if q.norm() <= 1e-9 {
        return Err(format!(
            "PCD header, line {l}: the VIEWPOINT quaternion ({} {} {} {}) has no direction",
            nums[3], nums[4], nums[5], nums[6]
        ));
    }
    Ok((
        Vector3::new(nums[0], nums[1], nums[2]),
        nalgebra::UnitQuaternion::from_quaternion(q),
    ))
}

/// One record's coordinates and normals as read, before the NaN check and the viewpoint.
struct Record {
    xyz: [f64; 3],
    normal_nan: bool,
}

fn ascii_records(body: &[u8], h: &Header, lay: &Layout) -> Result<Vec<Record>, String> {
    let text =
        std::str::from_utf8(body).map_err(|_| "ascii PCD: the data are not text".to_string())?;
    // the header's count is not trusted for the allocation: a record takes 2 bytes or more
    let mut out = Vec::with_capacity(h.points.min(1 << 22).min(body.len() / 2 + 1));
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    for i in 0..h.points {
        let Some((k, line)) = lines.next() else {
            return Err(format!(
                "ascii PCD: the header promises {} points, the data end after {i}",
                h.points
            ));
        };
        let line_no = h.data_line + k;
        let tokens: Vec<&str> = line.split_ascii_whitespace().collect();
        if tokens.len() < lay.values_per_record {
            return Err(format!(
                "ascii PCD, line {line_no}: {} values, the fields need {}",
                tokens.len(),
                lay.values_per_record
            ));
        }
        let value = |f: usize| -> Result<f64, String> {
            let t = tokens[lay.offsets[f].1];
            t.parse::<f64>().map_err(|_| {
                format!(
                    "ascii PCD, line {line_no}: {} = '{t}' is not a number",
                    h.fields[f].name
                )
            })
        };
        let mut xyz = [0.0; 3];
        for (v, &f) in xyz.iter_mut().zip(&lay.xyz) {
            *v = value(f)?;
        }
        let mut normal_nan = false;
        for &f in &lay.normals {
            normal_nan |= value(f)?.is_nan();
        }
        out.push(Record { xyz, normal_nan });
    }
    Ok(out)
}

/// Records from raw bytes: interleaved (`binary`) or one field after another (`columns`,
/// the decompressed `binary_compressed` layout).
fn binary_records(
    raw: &[u8],
    h: &Header,
    lay: &Layout,
    columns: bool,
) -> Result<Vec<Record>, String> {
    let n = h.points;
    // the byte where field f of record i starts
    let column_start: Vec<usize> = lay.offsets.iter().map(|&(o, _)| o * n).collect();
    let at = |f: usize, i: usize| -> usize {
        let width = h.fields[f].size * h.fields[f].count;
        if columns {
            column_start[f] + i * width
        } else {
            i * lay.record_bytes + lay.offsets[f].0
        }
    };
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let xyz = lay.xyz.map(|f| scalar(&raw[at(f, i)..], &h.fields[f]));
        let normal_nan = lay
            .normals
            .iter()
            .any(|&f| scalar(&raw[at(f, i)..], &h.fields[f]).is_nan());
        out.push(Record { xyz, normal_nan });
    }
    Ok(out)
}

/// The first value of a field, little-endian, as f64. `b` holds at least the field's bytes
/// (the callers checked the data size against the header).
fn scalar(b: &[u8], f: &Field) -> f64 {
    let mut w = [0u8; 8];
    w[..f.size].copy_from_slice(&b[..f.size]);
    match (f.kind, f.size) {
        (Kind::F, 4) => f64::from(f32::from_le_bytes([w[0], w[1], w[2], w[3]])),
        (Kind::F, _) => f64::from_le_bytes(w),
        (Kind::U, _) => u64::from_le_bytes(w) as f64,
        (Kind::I, s) => {
            // sign-extend from the field's width
            let shift = 64 - 8 * s as u32;
            ((i64::from_le_bytes(w) << shift) >> shift) as f64
        }
    }
}

fn decompress(body: &[u8], h: &Header, lay: &Layout) -> Result<Vec<u8>, String> {
    let word = |o: usize| -> Result<usize, String> {
        body.get(o..o + 4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
            .ok_or_else(|| {
                "binary_compressed PCD: the data end before the compressed and uncompressed sizes"
                    .to_string()
            })
    };
    let (compressed, uncompressed) = (word(0)?, word(4)?);
    let need = checked(h.points, lay.record_bytes)?;
    if uncompressed != need {
        return Err(format!(
            "binary_compressed PCD: the data decompress to {uncompressed} bytes, but {} points of {} bytes need {need}",
            h.points, lay.record_bytes
        ));
    }
    let data = body.get(8..8 + compressed).ok_or_else(|| {
        format!(
            "binary_compressed PCD: {compressed} compressed bytes announced, the file holds {}",
            body.len().saturating_sub(8)
        )
    })?;
    if need == 0 {
        return Ok(vec![]);
    }
    super::lzf::decompress(data, need).map_err(|e| format!("binary_compressed PCD: {e}"))
}

fn keep_valid(records: Vec<Record>, h: &Header) -> (Vec<Point3>, usize) {
    let (t, q) = &h.viewpoint;
    let identity = t.norm() == 0.0 && q.angle() == 0.0;
    let mut dropped = 0;
    let mut points = Vec::with_capacity(records.len());
    for r in records {
        if r.normal_nan || !r.xyz.iter().all(|v| v.is_finite()) {
            dropped += 1;
            continue;
        }
        let p = Point3::new(r.xyz[0], r.xyz[1], r.xyz[2]);
        points.push(if identity { p } else { q * p + t });
    }
    (points, dropped)
}

#[cfg(test)]
#[path = "pcd_tests.rs"]
mod tests;
