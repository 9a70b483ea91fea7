//! Stage `extrinsics`: each view's board pose `A_i = T_C←W` from its circle centres, seen by
//! the camera `intrinsics` estimated, on the perspective-bias-corrected centres: the
//! homography start of the paper's eq. 13–14, refined ([`robocal_core::solve::pose`]).

use robocal_core::geometry::Iso3;
use robocal_core::observation::ViewObs;
use robocal_core::solve::pose;

use crate::Result;
use crate::stage::{Ctx, Stage};
use crate::vocab::{CameraEstimate, Poses, Views};

/// Parameters of `extrinsics`.
#[derive(Debug, Clone, Default, PartialEq, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
#[schemars(rename = "ExtrinsicsParams")]
pub struct Params {}

crate::inputs! {
    /// Input of `extrinsics`: the camera and the views.
    pub struct Inputs<'a> {
        pub camera: &'a CameraEstimate,
        pub views: &'a Views,
    }
}

crate::outputs! {
    /// Output of `extrinsics`: each view's own pose.
    pub struct Outputs {
        pub poses: Poses,
    }
}

/// Stage `extrinsics`.
pub struct Extrinsics;

impl Stage for Extrinsics {
    const KIND: &'static str = "extrinsics";
    const SUMMARY: &'static str = "each view's board pose from its homography (paper eq. 13–14), refined, on the bias-corrected centres";
    type Params = Params;
    type Inputs<'a> = Inputs<'a>;
    type Outputs = Outputs;

    fn run(_ctx: &Ctx<'_>, _params: &Params, i: Inputs<'_>) -> Result<Outputs> {
        Ok(Outputs {
            poses: Poses(own_poses(i.camera, &i.views.views)?),
        })
    }
}

/// Each view's own A_i from the camera alone, on its perspective-bias-corrected centres.
pub fn own_poses(camera: &CameraEstimate, views: &[ViewObs]) -> Result<Vec<Iso3>> {
    views
        .iter()
        .zip(&camera.corrected)
        .map(|(v, c)| {
            let corrected = ViewObs {
                pixel: c.clone(),
                radius_mm: Vec::new(),
                ..v.clone()
            };
            Ok(pose::estimate(&camera.camera, &corrected)?)
        })
        .collect()
}
