//! Image decoding on arbitrary bytes, as a session's PNG, TIFF, BMP or JPEG file: an image of
//! the session's size, or an error naming the file; never a panic, and bounded memory (the
//! decoder's dimension and allocation limits stop decompression bombs).
#![no_main]

use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;

fuzz_target!(|data: &[u8]| {
    let dir = common::scratch();
    for ext in ["png", "tiff", "bmp", "jpg"] {
        let path = dir.join(format!("image.{ext}"));
        if std::fs::write(&path, data).is_ok() {
            let params = robocal_core::decode::Params::default();
            let _ = robocal_core::decode::decode(&path, 64, 48, &params);
        }
    }
});
