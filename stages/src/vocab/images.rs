//! Image files of one role, and the lazy set of their decoded rasters.
//!
//! A set that two nodes read (the board images: circles, and the stripe's ambient light) keeps
//! each image's compact samples from the first reader to the second, so that no image is
//! decoded twice.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

use robocal_core::decode::{self, Decoded};

use crate::Result;

/// Image files of one role, by pose or scan-frame index.
#[derive(Debug, Clone, PartialEq)]
pub struct ImagePaths {
    /// `board`, `stripe` or `scan`.
    pub role: &'static str,
    pub items: Vec<(usize, PathBuf)>,
}

/// Images to decode on demand, one at a time.
///
/// A set that more than one node reads (`readers`: the board images, which the circles and
/// the stripe's ambient light both need) keeps each image's decoder output from its first
/// reader until its last has read it, so that every image is decoded once (for 8-bit grey a
/// byte a pixel: 442 kB per 768 × 576 image). A set with one reader keeps nothing.
#[derive(Debug, Clone, PartialEq)]
pub struct Images {
    pub paths: ImagePaths,
    pub width: u32,
    pub height: u32,
    pub params: decode::Params,
    /// How many nodes read every image of the set.
    pub readers: usize,
    kept: Kept,
}

impl Images {
    pub fn new(
        paths: ImagePaths,
        width: u32,
        height: u32,
        params: decode::Params,
        readers: usize,
    ) -> Self {
        Self {
            paths,
            width,
            height,
            params,
            readers,
            kept: Kept::default(),
        }
    }

    /// Decodes the image of this pose or frame index, if the set has one.
    pub fn decode(&self, index: usize) -> Option<Result<Decoded>> {
        self.paths
            .items
            .iter()
            .find(|(i, _)| *i == index)
            .map(|(i, path)| self.read(*i, path))
    }

    /// Decodes item `index` of the set, at `path`: from what an earlier reader kept, or from
    /// the file (and kept for the readers after this one).
    pub fn read(&self, index: usize, path: &std::path::Path) -> Result<Decoded> {
        if self.readers <= 1 {
            return Ok(decode::decode(path, self.width, self.height, &self.params)?);
        }
        if let Some(samples) = self.kept.take(index) {
            return samples.to_decoded().map_err(|message| {
                robocal_core::Error::Decode {
                    path: path.to_path_buf(),
                    message,
                }
                .into()
            });
        }
        let (decoded, samples) =
            decode::decode_keeping(path, self.width, self.height, &self.params)?;
        self.kept.put(index, samples, self.readers - 1);
        Ok(decoded)
    }
}

/// What [`Images`] keeps: each image's samples and how many readers have yet to read them. Not
/// part of the set's value: a clone starts with nothing kept, and sets compare without it.
#[derive(Debug, Default)]
struct Kept(std::sync::Mutex<BTreeMap<usize, (Arc<decode::Samples>, usize)>>);

impl Kept {
    fn lock(&self) -> std::sync::MutexGuard<'_, BTreeMap<usize, (Arc<decode::Samples>, usize)>> {
        // A reader that panicked left the map as it was between two operations: still valid.
        self.0
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// The samples of `index`, dropped from the map when this is their last reader.
    fn take(&self, index: usize) -> Option<Arc<decode::Samples>> {
        let mut map = self.lock();
        let (samples, left) = map.get_mut(&index)?;
        let samples = Arc::clone(samples);
        *left -= 1;
        if *left == 0 {
            map.remove(&index);
        }
        Some(samples)
    }

    fn put(&self, index: usize, samples: decode::Samples, readers: usize) {
        if readers > 0 {
            self.lock().insert(index, (Arc::new(samples), readers));
        }
    }
}

impl Clone for Kept {
    fn clone(&self) -> Self {
        Self::default()
    }
}

impl PartialEq for Kept {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A set read by two nodes decodes each image once: the second read comes from what the
    /// first kept (it succeeds with the file gone), and after the last reader nothing is kept
    /// (a third read goes to the file again). A set with one reader keeps nothing.
    #[test]
    fn images_read_by_two_nodes_are_decoded_once() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("0.png");
        let grey: image::ImageBuffer<image::Luma<u8>, Vec<u8>> =
            image::ImageBuffer::from_fn(8, 6, |u, v| image::Luma([(u * 10 + v) as u8]));
        let set = |readers| {
            Images::new(
                ImagePaths {
                    role: "board",
                    items: vec![(0, path.clone())],
                },
                8,
                6,
                decode::Params::default(),
                readers,
            )
        };
        grey.save(&path).expect("write");
        let shared = set(2);
        let first = shared.decode(0).expect("item").expect("decoded");
        std::fs::remove_file(&path).expect("remove");
        let second = shared.decode(0).expect("item").expect("kept");
        assert_eq!(first.image.data, second.image.data);
        assert_eq!(second.image.at(3, 2), 32.0);
        let e = shared.decode(0).expect("item").expect_err("nothing kept");
        assert!(e.to_string().contains("0.png"), "{e}");
        grey.save(&path).expect("write");
        let single = set(1);
        single.decode(0).expect("item").expect("decoded");
        std::fs::remove_file(&path).expect("remove");
        assert!(
            single.decode(0).expect("item").is_err(),
            "one reader keeps nothing"
        );
        assert!(shared.decode(1).is_none(), "no such item");
    }
}
