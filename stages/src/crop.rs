//! Stage `crop`: the scan points inside a box of the robot base frame, the rest dropped: the
//! table, the stand or a fixture the laser lights beside the sphere, before the sphere fit.

use crate::Result;
use crate::stage::{Ctx, ParamsError, Stage};
use crate::vocab::PointCloud;

/// Parameters of `crop`: the box, base frame, mm; a corner left out leaves that side open.
#[derive(Debug, Clone, Default, PartialEq, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
#[schemars(rename = "CropParams")]
pub struct Params {
    /// The box's lower corner (x, y, z), mm.
    pub min_mm: Option<[f64; 3]>,
    /// Its upper corner (x, y, z), mm.
    pub max_mm: Option<[f64; 3]>,
}

crate::inputs! {
    /// Input of `crop`: a point cloud.
    pub struct Inputs<'a> {
        pub points: &'a PointCloud,
    }
}

crate::outputs! {
    /// Output of `crop`: the points inside the box, frames left empty dropped.
    pub struct Outputs {
        pub points: PointCloud,
    }
}

/// Stage `crop`.
pub struct Crop;

impl Stage for Crop {
    const KIND: &'static str = "crop";
    const SUMMARY: &'static str =
        "the scan points inside a box of the base frame, the rest dropped";
    type Params = Params;
    type Inputs<'a> = Inputs<'a>;
    type Outputs = Outputs;

    fn check(p: &Params) -> std::result::Result<(), ParamsError> {
        let corners = [("min_mm", p.min_mm), ("max_mm", p.max_mm)];
        for (key, corner) in corners {
            if corner.is_some_and(|c| !c.iter().all(|v| v.is_finite())) {
                return Err(ParamsError::at(key, "the corner must be finite"));
            }
        }
        if let (Some(lo), Some(hi)) = (p.min_mm, p.max_mm)
            && (0..3).any(|k| lo[k] >= hi[k])
        {
            return Err(ParamsError::at(
                "max_mm",
                "each coordinate must exceed min_mm's",
            ));
        }
        Ok(())
    }

    fn run(_ctx: &Ctx<'_>, p: &Params, i: Inputs<'_>) -> Result<Outputs> {
        Ok(Outputs {
            points: crop(i.points, p),
        })
    }
}

/// The points of `cloud` inside the box of `p`.
pub fn crop(cloud: &PointCloud, p: &Params) -> PointCloud {
    let inside = |q: &nalgebra::Point3<f64>| {
        (0..3).all(|k| {
            p.min_mm.is_none_or(|lo| q[k] >= lo[k]) && p.max_mm.is_none_or(|hi| q[k] <= hi[k])
        })
    };
    let mut out = cloud.clone();
    for f in &mut out.points {
        f.retain_by(|_, q| inside(q));
    }
    out.points.retain(|f| !f.base_mm.is_empty());
    out
}
