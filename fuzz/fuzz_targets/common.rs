//! Shared by the targets: a scratch directory per process, and images from fuzz bytes.

// Each target includes this file and uses part of it.
#![allow(dead_code)]

use std::path::PathBuf;

use robocal_core::decode::Gray;

/// A directory of this process's own, reused by every input (on tmpfs when there is one).
pub fn scratch() -> PathBuf {
    let base = if std::path::Path::new("/dev/shm").is_dir() {
        PathBuf::from("/dev/shm")
    } else {
        std::env::temp_dir()
    };
    let dir = base.join(format!("robocal-fuzz-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    dir
}

/// A grey image from fuzz bytes: the first two give its size (8 to 135 pixels a side), the
/// rest its pixels (repeated to fill it), 8-bit levels.
pub fn gray(data: &[u8]) -> Option<(Gray, &[u8])> {
    let (&w, rest) = data.split_first()?;
    let (&h, rest) = rest.split_first()?;
    let (w, h) = (8 + usize::from(w % 128), 8 + usize::from(h % 128));
    if rest.is_empty() {
        return None;
    }
    let px: Vec<f32> = rest.iter().cycle().take(w * h).map(|&b| f32::from(b)).collect();
    Some((
        Gray {
            width: w,
            height: h,
            data: px,
            max_level: 255.0,
        },
        rest,
    ))
}
