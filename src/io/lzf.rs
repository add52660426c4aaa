//! LZF decompression (Marc Lehmann's liblzf format), as PCL's `binary_compressed` PCD uses
//! it. A control byte `c < 32` starts a literal run of `c + 1` bytes; otherwise `c >> 5` is
//! a match length (7 means "add the next byte"), the match copies `len + 2` bytes from
//! `(c & 31) · 256 + next + 1` bytes back (overlapping copies repeat bytes). The output size
//! is known in advance: the stream must fill it exactly, and a stream that would write past
//! it or reach before its start is an error, never a panic.

/// The most one input byte can become: a match of 7 + 255 + 2 = 264 bytes from 3 bytes.
const MOST_PER_BYTE: usize = 88;

/// Decompresses `input` into exactly `expected` bytes. An `expected` that `input` could not
/// reach even as matches only is an error before anything is allocated: the size comes
/// from the file's header, and a few bytes must not reserve gigabytes.
pub(crate) fn decompress(input: &[u8], expected: usize) -> Result<Vec<u8>, String> {
    let most = input.len().saturating_mul(MOST_PER_BYTE);
    if expected > most {
        return Err(format!(
            "LZF: {} compressed bytes decompress to at most {most} bytes, the header says {expected}",
            input.len()
        ));
    }
    let mut out: Vec<u8> = Vec::with_capacity(expected);
    let mut i = 0usize;
    while i < input.len() {
        let ctrl = usize::from(input[i]);
        i += 1;
        if ctrl < 32 {
            let run = ctrl + 1;
            let Some(lit) = input.get(i..i + run) else {
                return Err(format!(
                    "LZF: literal run of {run} bytes at input byte {} passes the end of the data ({} bytes)",
                    i - 1,
                    input.len()
                ));
            };
            if out.len() + run > expected {
                return Err(overflow(expected));
            }
            out.extend_from_slice(lit);
            i += run;
            continue;
        }
        let mut len = ctrl >> 5;
        if len == 7 {
            len += usize::from(*input.get(i).ok_or_else(|| truncated(input.len()))?);
            i += 1;
        }
        let low = usize::from(*input.get(i).ok_or_else(|| truncated(input.len()))?);
        i += 1;
        let back = ((ctrl & 0x1f) << 8) + low + 1;
        let len = len + 2;
        if back > out.len() {
            return Err(format!(
                "LZF: a match reaches {back} bytes back at output byte {}, before the start",
                out.len()
            ));
        }
        if out.len() + len > expected {
            return Err(overflow(expected));
        }
        let start = out.len() - back;
        for k in 0..len {
            let b = out[start + k];
            out.push(b);
        }
    }
    if out.len() != expected {
        return Err(format!(
            "LZF: the data decompress to {} bytes, the header says {expected}",
            out.len()
        ));
    }
    Ok(out)
}

fn overflow(expected: usize) -> String {
    format!("LZF: the data decompress to more than the {expected} bytes the header says")
}

fn truncated(n: usize) -> String {
    format!("LZF: the compressed data ({n} bytes) end inside a match")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A literal-and-match encoder for tests: greedy, brute-force search of the last 8 KiB,
    /// written from the format's definition (not from the decoder).
    fn compress(data: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        let mut lit: Vec<u8> = Vec::new();
        let flush = |lit: &mut Vec<u8>, out: &mut Vec<u8>| {
            for chunk in lit.chunks(32) {
                out.push((chunk.len() - 1) as u8);
                out.extend_from_slice(chunk);
            }
            lit.clear();
        };
        let mut i = 0;
        while i < data.len() {
            let mut best = (0usize, 0usize); // (len, back)
            for back in 1..=i.min(8192) {
                let mut l = 0;
                while i + l < data.len() && l < 264 && data[i + l - back] == data[i + l] {
                    l += 1;
                }
                if l > best.0 {
                    best = (l, back);
                }
            }
            if best.0 >= 3 {
                flush(&mut lit, &mut out);
                let (l, back) = (best.0 - 2, best.1 - 1);
                if l < 7 {
                    out.push(((l << 5) | (back >> 8)) as u8);
                } else {
                    out.push(((7 << 5) | (back >> 8)) as u8);
                    out.push((l - 7) as u8);
                }
                out.push((back & 0xff) as u8);
                i += best.0;
            } else {
                lit.push(data[i]);
                i += 1;
            }
        }
        flush(&mut lit, &mut out);
        out
    }

    #[test]
    fn round_trips_literals_short_long_and_overlapping_matches() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut data: Vec<u8> = b"abcabcabcabcabcabcabcabc".to_vec(); // overlapping match
        data.extend(std::iter::repeat_n(7u8, 600)); // long runs, len byte
        data.extend((0..3000).map(|_| rng.random::<u8>())); // incompressible
        data.extend_from_within(100..900); // far match
        for n in [0, 1, 31, 32, 33, data.len()] {
            let part = &data[..n];
            let c = compress(part);
            assert_eq!(decompress(&c, part.len()).unwrap(), part, "n = {n}");
        }
        assert!(compress(&data).len() < data.len() - 1000);
    }

    #[test]
    fn a_known_stream_decodes() {
        // "aaaaa": literal 'a', then a match of 4 from 1 byte back
        assert_eq!(decompress(&[0, b'a', 2 << 5, 0], 5).unwrap(), b"aaaaa");
    }

    #[test]
    fn the_densest_stream_decodes_and_a_size_beyond_it_is_refused_before_allocating() {
        // one literal, then matches of the longest length (264 bytes from 3)
        let mut c = vec![0, b'z'];
        for _ in 0..100 {
            c.extend([0xe0, 255, 0]);
        }
        let n = 1 + 100 * 264;
        assert_eq!(decompress(&c, n).unwrap(), vec![b'z'; n]);
        // a few bytes that claim 4 GiB: refused by size, not by the allocator
        let e = decompress(&[0, b'a'], u32::MAX as usize).unwrap_err();
        assert!(
            e.contains("2 compressed bytes decompress to at most 176 bytes"),
            "{e}"
        );
    }

    #[test]
    fn corrupt_streams_are_errors_not_panics() {
        let c = compress(b"hello hello hello hello");
        assert!(decompress(&c, 22).unwrap_err().contains("more than"));
        assert!(decompress(&c, 30).unwrap_err().contains("header says 30"));
        assert!(decompress(&c[..c.len() - 1], 23).is_err());
        assert!(decompress(&[5, 1, 2], 6)
            .unwrap_err()
            .contains("passes the end"));
        assert!(decompress(&[0x20, 9], 8)
            .unwrap_err()
            .contains("before the start"));
        assert!(decompress(&[0, 1, 0xe0], 10)
            .unwrap_err()
            .contains("end inside"));
        // every truncation and every single-byte corruption: no panic
        for n in 0..c.len() {
            let _ = decompress(&c[..n], 23);
            let mut d = c.clone();
            d[n] ^= 0xa5;
            let _ = decompress(&d, 23);
        }
    }
}
