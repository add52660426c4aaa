//! E57 (every point cloud, posed): read_e57. Every 1024-byte page of an E57 file ends in
//! the CRC-32C of the page, so nearly every mutation fails the first checksum: each input
//! is read as it is, then once more with the checksums of its pages made right, which lets
//! the mutations reach the XML section and the binary sections behind it.
#![no_main]
use libfuzzer_sys::fuzz_target;

const PAGE: usize = 1024;

/// CRC-32C (Castagnoli, reflected 0x82F63B78), as E57 pages carry it.
fn crc32c(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in bytes {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 == 1 {
                (crc >> 1) ^ 0x82F6_3B78
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

fuzz_target!(|data: &[u8]| {
    warpfit_fuzz::with_file("e57", data, |path| {
        let _ = warpfit::io::e57::read_e57(path);
    });
    let mut fixed = data.to_vec();
    for page in fixed.chunks_exact_mut(PAGE) {
        let crc = crc32c(&page[..PAGE - 4]);
        page[PAGE - 4..].copy_from_slice(&crc.to_be_bytes());
    }
    if fixed != data {
        warpfit_fuzz::with_file("e57", &fixed, |path| {
            let _ = warpfit::io::e57::read_e57(path);
        });
    }
});
