//! Image decoding: an image file to a grey-level raster.
//!
//! PNG, TIFF and BMP, 8- or 16-bit, grey or RGB(A); RGB is converted by Rec. 601 luminance
//! (0.299 R + 0.587 G + 0.114 B). JPEG is accepted with a warning: its compression moves edges.
//! Grey levels stay on the image's own scale (0–255 or 0–65535), the scale the session's noise
//! is stated in. The size must be `camera.width` × `camera.height` of session.yaml.

// Reads files: no indexing that can panic on what they hold.
#![deny(clippy::indexing_slicing)]

use std::path::Path;

use image::{ColorType, ImageDecoder, ImageFormat, ImageReader};

use crate::{Error, Result};

/// The largest image accepted, in pixels per side; larger files are refused before decoding.
pub const MAX_SIDE_PX: u32 = 16_384;

/// A grey-level raster, row-major; pixel (u, v) is `data[v·width + u]`, centre of the top-left
/// pixel at (0, 0).
#[derive(Debug, Clone)]
pub struct Gray {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
    /// The full-scale grey level: 255 or 65535.
    pub max_level: f32,
}

impl Gray {
    /// Grey level at integer pixel (u, v); the caller keeps (u, v) inside the image (the
    /// detectors' inner loops: an index out of it is a bug of theirs, which the fuzz targets
    /// look for, not something a file can cause).
    #[inline]
    #[allow(clippy::indexing_slicing)]
    pub fn at(&self, u: usize, v: usize) -> f32 {
        self.data[v * self.width + u]
    }

    /// A raster of `width` × `height` from a function of (u, v).
    pub fn from_fn(
        width: usize,
        height: usize,
        max_level: f32,
        f: impl Fn(usize, usize) -> f32,
    ) -> Self {
        let mut data = Vec::with_capacity(width * height);
        for v in 0..height {
            for u in 0..width {
                data.push(f(u, v));
            }
        }
        Self {
            width,
            height,
            data,
            max_level,
        }
    }
}

/// A decoded image and what the decoder noticed.
#[derive(Debug, Clone)]
pub struct Decoded {
    pub image: Gray,
    /// E.g. "JPEG compression moves edges"; empty for lossless files.
    pub warnings: Vec<String>,
}

/// Parameters of `decode`.
#[derive(Debug, Clone, Default, PartialEq, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
#[schemars(rename = "DecodeParams")]
pub struct Params {
    /// Refuse JPEG instead of warning.
    #[serde(default)]
    pub reject_jpeg: bool,
}

/// Reads one image and checks its size against session.yaml's `camera`.
///
/// The file is opened once: the header's size is checked on the decoder that then reads the
/// pixels, into a byte buffer kept by each thread for its next image (a fresh buffer for every
/// image was a zeroed allocation of its whole size, 2% of a session's instructions), and
/// converted from there to grey levels.
pub fn decode(path: &Path, width: u32, height: u32, params: &Params) -> Result<Decoded> {
    read(path, width, height, params, |color, w, h, bytes| {
        to_gray(color, w, h, bytes)
    })
    .map(|(image, warnings)| Decoded { image, warnings })
}

/// [`decode`], and the decoder's output as it came, for another reader of the same image
/// ([`Samples::to_decoded`] gives it the same grey levels without reading the file again).
pub fn decode_keeping(
    path: &Path,
    width: u32,
    height: u32,
    params: &Params,
) -> Result<(Decoded, Samples)> {
    let ((image, mut samples), warnings) =
        read(path, width, height, params, |color, w, h, bytes| {
            let samples = Samples {
                color,
                width: w,
                height: h,
                bytes: bytes.to_vec(),
                warnings: Vec::new(),
            };
            Ok((to_gray(color, w, h, bytes)?, samples))
        })?;
    samples.warnings.clone_from(&warnings);
    Ok((Decoded { image, warnings }, samples))
}

/// A decoder's output kept for a later reader: the samples as the file held them (8-bit grey:
/// one byte a pixel, a quarter of the grey levels' size).
#[derive(Debug, Clone)]
pub struct Samples {
    color: ColorType,
    width: usize,
    height: usize,
    bytes: Vec<u8>,
    warnings: Vec<String>,
}

impl Samples {
    /// The image [`decode`] gave, again.
    pub fn to_decoded(&self) -> std::result::Result<Decoded, String> {
        Ok(Decoded {
            image: to_gray(self.color, self.width, self.height, &self.bytes)?,
            warnings: self.warnings.clone(),
        })
    }
}

/// Opens, checks and decodes one image; `convert` gets the decoder's output (color type,
/// width, height, bytes). Returns what it made and the warnings.
fn read<T>(
    path: &Path,
    width: u32,
    height: u32,
    params: &Params,
    convert: impl FnOnce(ColorType, usize, usize, &[u8]) -> std::result::Result<T, String>,
) -> Result<(T, Vec<String>)> {
    let fail = |message: String| Error::Decode {
        path: path.to_path_buf(),
        message,
    };
    let mut reader = ImageReader::open(path)
        .map_err(|e| Error::io(path, e))?
        .with_guessed_format()
        .map_err(|e| Error::io(path, e))?;
    let format = reader.format();
    let mut warnings = Vec::new();
    match format {
        Some(ImageFormat::Png | ImageFormat::Tiff | ImageFormat::Bmp) => {}
        Some(ImageFormat::Jpeg) if params.reject_jpeg => {
            return Err(fail(
                "JPEG is refused by this configuration (decode.reject_jpeg)".into(),
            ));
        }
        Some(ImageFormat::Jpeg) => {
            warnings.push("JPEG: lossy compression moves edges; prefer PNG".to_string());
        }
        Some(f) => {
            return Err(fail(format!(
                "{f:?} images are not part of robocal-session/1"
            )));
        }
        None => {
            return Err(fail(
                "not a PNG, TIFF, BMP or JPEG file (unrecognised signature)".into(),
            ));
        }
    }
    // No buffer beyond an image of the session's size at 16-bit RGBA (plus the decoder's own
    // working memory) is ever needed, so a file that claims more is refused rather than
    // decompressed.
    let max_alloc = u64::from(width) * u64::from(height) * 8 + (16 << 20);
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(max_alloc);
    reader.limits(limits);
    let decoder = reader
        .into_decoder()
        .map_err(|e| fail(format!("cannot read the image header: {e}")))?;
    let (w, h) = decoder.dimensions();
    if w > MAX_SIDE_PX || h > MAX_SIDE_PX {
        return Err(fail(format!(
            "{w} × {h} pixels exceeds the {MAX_SIDE_PX}-pixel limit"
        )));
    }
    if (w, h) != (width, height) {
        return Err(fail(format!(
            "the image is {w} × {h} pixels but session.yaml's camera is {width} × {height}"
        )));
    }
    let color = decoder.color_type();
    let bytes = usize::try_from(decoder.total_bytes())
        .ok()
        .filter(|&b| b as u64 <= max_alloc)
        .ok_or_else(|| fail("the decoded image would exceed the decode limit".into()))?;
    let made = BYTES.with_borrow_mut(|buf| {
        buf.resize(bytes, 0);
        let buf = buf.as_mut_slice();
        decoder
            .read_image(buf)
            .map_err(|e| format!("cannot decode: {e}"))?;
        convert(color, w as usize, h as usize, buf)
    });
    Ok((made.map_err(fail)?, warnings))
}

thread_local! {
    /// The decoder's output of this thread's last image, reused for its next: as large as the
    /// largest image the thread has read (a 768 × 576 grey PNG: 442 kB).
    static BYTES: std::cell::RefCell<Vec<u8>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Grey levels of a decoder's output: `bytes` of `color`, native-endian for 16-bit samples.
fn to_gray(
    color: ColorType,
    w: usize,
    h: usize,
    bytes: &[u8],
) -> std::result::Result<Gray, String> {
    let luma = |r: f32, g: f32, b: f32| 0.299 * r + 0.587 * g + 0.114 * b;
    let u16_at = |b: &[u8], k: usize| -> f32 {
        match b.get(2 * k..2 * k + 2) {
            Some(&[lo, hi]) => f32::from(u16::from_ne_bytes([lo, hi])),
            _ => 0.0,
        }
    };
    let (data, max_level): (Vec<f32>, f32) = match color {
        ColorType::L8 => (bytes.iter().map(|&l| f32::from(l)).collect(), 255.0),
        ColorType::La8 => (
            bytes
                .as_chunks::<2>()
                .0
                .iter()
                .map(|[l, _]| f32::from(*l))
                .collect(),
            255.0,
        ),
        ColorType::L16 => (
            bytes
                .as_chunks::<2>()
                .0
                .iter()
                .map(|&l| f32::from(u16::from_ne_bytes(l)))
                .collect(),
            65535.0,
        ),
        ColorType::La16 => (
            bytes
                .as_chunks::<4>()
                .0
                .iter()
                .map(|la| u16_at(la, 0))
                .collect(),
            65535.0,
        ),
        ColorType::Rgb8 => (
            bytes
                .as_chunks::<3>()
                .0
                .iter()
                .map(|[r, g, b]| luma((*r).into(), (*g).into(), (*b).into()))
                .collect(),
            255.0,
        ),
        ColorType::Rgba8 => (
            bytes
                .as_chunks::<4>()
                .0
                .iter()
                .map(|[r, g, b, _]| luma((*r).into(), (*g).into(), (*b).into()))
                .collect(),
            255.0,
        ),
        ColorType::Rgb16 => (
            bytes
                .as_chunks::<6>()
                .0
                .iter()
                .map(|p| luma(u16_at(p, 0), u16_at(p, 1), u16_at(p, 2)))
                .collect(),
            65535.0,
        ),
        ColorType::Rgba16 => (
            bytes
                .as_chunks::<8>()
                .0
                .iter()
                .map(|p| luma(u16_at(p, 0), u16_at(p, 1), u16_at(p, 2)))
                .collect(),
            65535.0,
        ),
        other => {
            return Err(format!(
                "unsupported pixel type {other:?}: robocal-session/1 images are 8- or 16-bit grey or RGB"
            ));
        }
    };
    if data.len() != w * h {
        return Err("decoded pixel count does not match the header".into());
    }
    Ok(Gray {
        width: w,
        height: h,
        data,
        max_level,
    })
}

#[cfg(test)]
#[allow(clippy::indexing_slicing)]
mod tests {
    use super::*;
    use image::{ImageBuffer, Luma, Rgb};

    #[test]
    fn formats_depths_and_sizes() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = Params::default();
        let g8: ImageBuffer<Luma<u8>, Vec<u8>> =
            ImageBuffer::from_fn(8, 6, |u, v| Luma([(u * 10 + v) as u8]));
        let g16: ImageBuffer<Luma<u16>, Vec<u16>> =
            ImageBuffer::from_fn(8, 6, |u, v| Luma([(u * 1000 + v) as u16]));
        let rgb: ImageBuffer<Rgb<u8>, Vec<u8>> =
            ImageBuffer::from_fn(8, 6, |_, _| Rgb([100, 150, 200]));
        for (name, save) in [
            (
                "a.png",
                Box::new(|path: &Path| g8.save(path))
                    as Box<dyn Fn(&Path) -> image::ImageResult<()>>,
            ),
            ("a.tif", Box::new(|path: &Path| g8.save(path))),
            ("a.bmp", Box::new(|path: &Path| g8.save(path))),
        ] {
            let path = dir.path().join(name);
            save(&path).expect("write");
            let d = decode(&path, 8, 6, &p).expect(name);
            assert_eq!(
                (d.image.width, d.image.height, d.image.max_level),
                (8, 6, 255.0),
                "{name}"
            );
            assert_eq!(d.image.at(3, 2), 32.0, "{name}");
            assert!(d.warnings.is_empty());
        }
        let path = dir.path().join("b.png");
        g16.save(&path).expect("write");
        let d = decode(&path, 8, 6, &p).expect("16-bit");
        assert_eq!((d.image.max_level, d.image.at(3, 2)), (65535.0, 3002.0));
        let path = dir.path().join("c.png");
        rgb.save(&path).expect("write");
        let d = decode(&path, 8, 6, &p).expect("rgb");
        // Rec. 601 luminance of (100, 150, 200).
        assert!(
            (d.image.at(0, 0) - 140.75).abs() < 1e-3,
            "{}",
            d.image.at(0, 0)
        );
        let path = dir.path().join("d.jpg");
        rgb.save(&path).expect("write");
        let d = decode(&path, 8, 6, &p).expect("jpeg");
        assert_eq!(d.warnings.len(), 1, "JPEG warns");
        let e = decode(&path, 8, 6, &Params { reject_jpeg: true }).expect_err("refused");
        assert!(e.to_string().contains("refused"), "{e}");
        // Wrong size, and not an image at all: errors naming the file.
        let path = dir.path().join("a.png");
        let e = decode(&path, 9, 6, &p).expect_err("size").to_string();
        assert!(
            e.contains("a.png") && e.contains("8 × 6") && e.contains("9 × 6"),
            "{e}"
        );
        let junk = dir.path().join("junk.png");
        std::fs::write(&junk, b"not an image").expect("write");
        let e = decode(&junk, 8, 6, &p).expect_err("junk").to_string();
        assert!(e.contains("junk.png"), "{e}");
        let trunc = dir.path().join("trunc.png");
        let bytes = std::fs::read(&path).expect("read");
        std::fs::write(&trunc, &bytes[..bytes.len() / 2]).expect("write");
        let e = decode(&trunc, 8, 6, &p).expect_err("truncated").to_string();
        assert!(e.contains("trunc.png"), "{e}");
    }
}
