//! Stage `decode`: a role's image files as a lazy set of grey-level rasters, which each
//! consumer decodes one image at a time ([`robocal_core::decode`] does the decoding).

use crate::Result;
use crate::stage::{Ctx, Stage};
use crate::vocab::{ImagePaths, Images};

pub use robocal_core::decode::Params;

crate::inputs! {
    /// Input of `decode`: the files of one role (board, stripe, scan).
    pub struct Inputs<'a> {
        pub path: &'a ImagePaths,
    }
}

crate::outputs! {
    /// Output of `decode`: the images, decoded on demand at the session's size.
    pub struct Outputs {
        pub image: Images,
    }
}

/// Stage `decode`.
pub struct Decode;

impl Stage for Decode {
    const KIND: &'static str = "decode";
    const SUMMARY: &'static str = "image files (PNG, TIFF, BMP; JPEG with a warning) to grey levels, size checked; lazily, one image at a time for each consumer";
    type Params = Params;
    type Inputs<'a> = Inputs<'a>;
    type Outputs = Outputs;

    fn run(ctx: &Ctx<'_>, params: &Params, i: Inputs<'_>) -> Result<Outputs> {
        Ok(Outputs {
            image: Images::new(
                i.path.clone(),
                ctx.session.meta.width,
                ctx.session.meta.height,
                params.clone(),
                ctx.readers,
            ),
        })
    }
}
