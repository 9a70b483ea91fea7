//! The stripe extractor on arbitrary images: on a board (stripe image against a board image,
//! both from the input) and in a scan frame. Centres or a reason, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;

fuzz_target!(|data: &[u8]| {
    let Some((stripe, rest)) = common::gray(data) else {
        return;
    };
    let params = robocal_stages::stripe::Params::default();
    let mut board = stripe.clone();
    for (k, v) in board.data.iter_mut().enumerate() {
        *v = f32::from(rest[(k * 7 + 3) % rest.len()]);
    }
    let _ = robocal_stages::stripe::extract_on_board(&stripe, &board, None, &params);
    let _ = robocal_stages::stripe::extract_scan(&stripe, rest[0] & 1 == 0, &params);
});
