//! Zhang's own data (MSR-TR-98-71, datasets/real/zhang-msr): from his corner
//! correspondences, our estimator must land on his published camera.

use std::path::PathBuf;

use nalgebra::Vector2;
use robocal_core::observation::ViewObs;
use robocal_core::solve::params::DistortionModel;
use robocal_stages::intrinsics::{self, Params};

fn dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../datasets/real/zhang-msr")
}

fn numbers(name: &str) -> Vec<f64> {
    let path = dir().join(name);
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e} (the repository's datasets/real)", path.display()));
    text.split_whitespace()
        .map(|t| {
            t.parse::<f64>()
                .unwrap_or_else(|e| panic!("{}: {t}: {e}", path.display()))
        })
        .collect()
}

fn pairs(v: &[f64]) -> Vec<Vector2<f64>> {
    v.chunks_exact(2)
        .map(|p| Vector2::new(p[0], p[1]))
        .collect()
}

pub fn views() -> Vec<ViewObs> {
    let model = pairs(&numbers("Model.txt"));
    (1..=5)
        .map(|k| {
            let pixel = pairs(&numbers(&format!("data{k}.txt")));
            assert_eq!(
                pixel.len(),
                model.len(),
                "data{k}.txt has one corner per model point"
            );
            ViewObs {
                pose: k - 1,
                world_mm: model.clone(),
                pixel,
                radius_mm: Vec::new(),
            }
        })
        .collect()
}

#[test]
fn zhang_published_camera() {
    let params = Params {
        distortion: DistortionModel::K1K2,
        centroid_bias: false,
    };
    let est = intrinsics::estimate(&views(), &params).expect("Zhang's data calibrates");
    let k = est.camera.intrinsics;
    let d = est.camera.distortion;
    eprintln!(
        "zhang: fu {:.3} fv {:.3} u0 {:.3} v0 {:.3} k1 {:.6} k2 {:.6} rms {:.4} px; sd {:?}",
        k.fu, k.fv, k.u0, k.v0, d.k1, d.k2, est.rms_px, est.camera_sd
    );
    // Published (with skew γ = 0.2045): α 832.5, β 832.53, u0 303.959, v0 206.585,
    // k1 −0.228601, k2 0.190353. Our model has no skew: γ = 0.2 px couples into u0 through
    // γ·v0/β ≈ 0.05 px, and dropping a free parameter moves the others by a fraction of their
    // standard deviations (fu, fv 1.4 px; u0, v0 0.7 px; k1 0.004; k2 0.025 on this data).
    // Measured: 0.29, 0.29, 0.11, 0.21 px, 7e-5, 7e-4. Tolerances: one standard deviation.
    assert!((k.fu - 832.5).abs() < 1.0, "fu {}", k.fu);
    assert!((k.fv - 832.53).abs() < 1.0, "fv {}", k.fv);
    assert!((k.u0 - 303.959).abs() < 1.0, "u0 {}", k.u0);
    assert!((k.v0 - 206.585).abs() < 1.0, "v0 {}", k.v0);
    assert!((d.k1 + 0.228601).abs() < 0.005, "k1 {}", d.k1);
    assert!((d.k2 - 0.190353).abs() < 0.02, "k2 {}", d.k2);
    // Zhang reports about 0.33 px of residual on these corners.
    assert!(est.rms_px < 0.4, "rms {}", est.rms_px);
}

#[test]
fn zhang_published_pinhole_camera() {
    // all-calibration-results.txt: Zhang's solution without distortion, α 867.307,
    // γ 0.05411, β 867.194, u0 299.159, v0 218.676.
    let params = Params {
        distortion: DistortionModel::None,
        centroid_bias: false,
    };
    let est = intrinsics::estimate(&views(), &params).expect("calibrates");
    let k = est.camera.intrinsics;
    eprintln!(
        "zhang pinhole: fu {:.3} fv {:.3} u0 {:.3} v0 {:.3} rms {:.4}; sd {:?}",
        k.fu, k.fv, k.u0, k.v0, est.rms_px, est.camera_sd
    );
    // His skew is 0.054 px, a quarter of the distorted model's: dropping it moves the rest by
    // far less than their standard deviations (fu, fv 5 px; u0, v0 1.2–1.5 px here).
    // Measured: within 0.08 px.
    for (ours, his) in [
        (k.fu, 867.307),
        (k.fv, 867.194),
        (k.u0, 299.159),
        (k.v0, 218.676),
    ] {
        assert!((ours - his).abs() < 0.5, "{ours} vs {his}");
    }
    // Without distortion the same corners fit 3× worse (Zhang: ≈ 1.1 px).
    assert!(est.rms_px > 1.0 && est.rms_px < 1.2, "rms {}", est.rms_px);
}
