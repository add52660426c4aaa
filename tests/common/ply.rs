//! A small PLY reader of the tests' own, independent of warpfit's (and of `ply-rs-bw`): the
//! header's format, comments, elements and properties, and the data of binary little-endian
//! files (any scalar type; lists of faces). Enough to read back what warpfit writes.

/// A property's type: a scalar, or a list (count type, item type).
#[derive(Clone, Debug, PartialEq)]
pub enum Kind {
    Scalar(String),
    List(String, String),
}

#[derive(Clone, Debug)]
pub struct Element {
    pub name: String,
    pub count: usize,
    pub properties: Vec<(String, Kind)>,
    /// One row per element: its scalars in property order (lists in `lists`).
    pub rows: Vec<Vec<f64>>,
    /// One row per element: its lists in property order.
    pub lists: Vec<Vec<Vec<u64>>>,
}

impl Element {
    /// The column of scalar property `name`.
    pub fn column(&self, name: &str) -> Vec<f64> {
        let scalars: Vec<&String> = self
            .properties
            .iter()
            .filter(|(_, k)| matches!(k, Kind::Scalar(_)))
            .map(|(n, _)| n)
            .collect();
        let i = scalars
            .iter()
            .position(|n| *n == name)
            .unwrap_or_else(|| panic!("no property {name}"));
        self.rows.iter().map(|r| r[i]).collect()
    }
}

#[derive(Clone, Debug)]
pub struct Ply {
    pub format: String,
    pub comments: Vec<String>,
    pub elements: Vec<Element>,
    /// The header's text, `end_header` line included.
    pub header: String,
}

impl Ply {
    pub fn element(&self, name: &str) -> &Element {
        self.elements
            .iter()
            .find(|e| e.name == name)
            .unwrap_or_else(|| panic!("no element {name}"))
    }
}

fn size_of(t: &str) -> usize {
    match t {
        "char" | "uchar" | "int8" | "uint8" => 1,
        "short" | "ushort" | "int16" | "uint16" => 2,
        "int" | "uint" | "float" | "int32" | "uint32" | "float32" => 4,
        "double" | "float64" => 8,
        _ => panic!("unknown PLY type {t}"),
    }
}

fn value(t: &str, b: &[u8]) -> f64 {
    match t {
        "char" | "int8" => f64::from(b[0] as i8),
        "uchar" | "uint8" => f64::from(b[0]),
        "short" | "int16" => f64::from(i16::from_le_bytes([b[0], b[1]])),
        "ushort" | "uint16" => f64::from(u16::from_le_bytes([b[0], b[1]])),
        "int" | "int32" => f64::from(i32::from_le_bytes(b[..4].try_into().unwrap())),
        "uint" | "uint32" => f64::from(u32::from_le_bytes(b[..4].try_into().unwrap())),
        "float" | "float32" => f64::from(f32::from_le_bytes(b[..4].try_into().unwrap())),
        "double" | "float64" => f64::from_le_bytes(b[..8].try_into().unwrap()),
        _ => panic!("unknown PLY type {t}"),
    }
}

/// Parses a binary little-endian PLY; panics on anything else or a short file, and checks
/// that the data ends where the file does.
pub fn parse(bytes: &[u8]) -> Ply {
    let end = b"end_header\n";
    let at = bytes
        .windows(end.len())
        .position(|w| w == end)
        .expect("a PLY header")
        + end.len();
    let header = String::from_utf8(bytes[..at].to_vec()).expect("an ASCII header");
    let mut lines = header.lines();
    assert_eq!(lines.next(), Some("ply"));
    let mut format = String::new();
    let mut comments = Vec::new();
    let mut elements: Vec<Element> = Vec::new();
    for line in lines {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["format", f, "1.0"] => format = f.to_string(),
            ["comment", ..] => comments.push(line["comment ".len()..].to_string()),
            ["element", name, count] => elements.push(Element {
                name: name.to_string(),
                count: count.parse().unwrap(),
                properties: vec![],
                rows: vec![],
                lists: vec![],
            }),
            ["property", "list", c, t, name] => elements
                .last_mut()
                .unwrap()
                .properties
                .push((name.to_string(), Kind::List(c.to_string(), t.to_string()))),
            ["property", t, name] => elements
                .last_mut()
                .unwrap()
                .properties
                .push((name.to_string(), Kind::Scalar(t.to_string()))),
            ["end_header"] => {}
            _ => panic!("PLY header line {line:?}"),
        }
    }
    assert_eq!(format, "binary_little_endian", "{header}");
    let mut pos = at;
    for e in &mut elements {
        for _ in 0..e.count {
            let mut row = Vec::new();
            let mut lists = Vec::new();
            for (_, kind) in &e.properties {
                match kind {
                    Kind::Scalar(t) => {
                        row.push(value(t, &bytes[pos..pos + size_of(t)]));
                        pos += size_of(t);
                    }
                    Kind::List(c, t) => {
                        let n = value(c, &bytes[pos..pos + size_of(c)]) as usize;
                        pos += size_of(c);
                        let items = (0..n)
                            .map(|k| {
                                let s = pos + k * size_of(t);
                                value(t, &bytes[s..s + size_of(t)]) as u64
                            })
                            .collect();
                        pos += n * size_of(t);
                        lists.push(items);
                    }
                }
            }
            e.rows.push(row);
            e.lists.push(lists);
        }
    }
    assert_eq!(pos, bytes.len(), "the data ends where the file does");
    Ply {
        format,
        comments,
        elements,
        header,
    }
}
