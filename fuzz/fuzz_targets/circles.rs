//! The circle detector on arbitrary images: labelled circles or a reason, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use robocal_core::session::{Markers, Polarity, Target};

#[path = "common.rs"]
mod common;

fuzz_target!(|data: &[u8]| {
    let Some((image, rest)) = common::gray(data) else {
        return;
    };
    let target = Target {
        rows: 3 + u32::from(rest[0] % 5),
        cols: 3 + u32::from(rest[rest.len() / 2] % 6),
        pitch_mm: 5.0,
        diameter_mm: 2.5,
        markers: Some(Markers {
            cells: vec![[0, 0], [0, 1], [1, 0]],
            diameter_mm: 3.5,
        }),
        polarity: if rest[0] & 1 == 0 {
            Polarity::DarkOnLight
        } else {
            Polarity::LightOnDark
        },
    };
    let _ = robocal_stages::circles::detect(&image, &target, &Default::default());
});
