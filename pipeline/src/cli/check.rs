//! `robocal check SESSION_DIR…`: read sessions with the strict reader and report every
//! problem, `file:line:column: message`. Exit 0 if all are valid, 1 otherwise.

use std::path::PathBuf;
use std::process::ExitCode;

use robocal_core::session::{Polarity, RobotColumns, RobotPose, Session};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Session directories (each holds a session.yaml).
    #[arg(required = true)]
    pub sessions: Vec<PathBuf>,
    /// Read the files only: do not decode the board images to count the usable views.
    #[arg(long)]
    pub no_detect: bool,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let mut bad = 0;
    for dir in &args.sessions {
        match Session::read(dir) {
            Ok(s) => {
                let scan = s.scan.as_ref().map_or(0, Vec::len);
                println!(
                    "{}: ok — {} ({}), {} poses, {} scan frames, recorded {}",
                    dir.display(),
                    s.meta.session_id,
                    s.meta.station,
                    s.poses.len(),
                    scan,
                    s.meta.recorded_at
                );
                for line in conventions(&s) {
                    println!("  {line}");
                }
                if !args.no_detect {
                    for line in usable_views(&s) {
                        println!("  {line}");
                    }
                }
            }
            Err(e) => {
                bad += 1;
                eprintln!("{e}");
            }
        }
    }
    Ok(if bad == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

/// The session's conventions in words, so that a wrong one is seen before a calibration: the
/// format, the robot columns and their units, the target, the images; and a warning where
/// the flange positions span so little that millimetres were probably written in metres.
pub fn conventions(s: &Session) -> Vec<String> {
    let m = &s.meta;
    let mut out = vec![format!("format: robocal-session/{}", m.format_version)];
    out.push(match s.robot_columns {
        RobotColumns::Joints => format!(
            "robot: encoder readings j1..j6 in degrees, through the DH table of session.yaml{}",
            m.robot
                .as_ref()
                .and_then(|r| r.model.as_deref())
                .map(|x| format!(" ({x})"))
                .unwrap_or_default()
        ),
        RobotColumns::Flange(layout) => format!("robot: {}", layout.describe()),
        RobotColumns::None => "robot: none (a bench session: camera and laser plane only)".into(),
    });
    let t = &m.target;
    let markers = match &t.markers {
        Some(mk) => format!(
            "markers of {} mm at {:?} fix the labels",
            mk.diameter_mm, mk.cells
        ),
        None => {
            let turn = if t.rows == t.cols { "90°" } else { "180°" };
            format!(
                "no markers: labels known up to a {turn} turn of the grid, from its outer rows and columns{}",
                if m.robot.is_some() {
                    "; resolved from the robot"
                } else {
                    ""
                }
            )
        }
    };
    let polarity = match t.polarity {
        Polarity::DarkOnLight => "dark on light",
        Polarity::LightOnDark => "light on dark",
    };
    out.push(format!(
        "target: {} × {} circles, pitch {} mm, diameter {} mm, {polarity}; {markers}",
        t.rows, t.cols, t.pitch_mm, t.diameter_mm
    ));
    let stripes = s.poses.iter().filter(|p| p.stripe_image.is_some()).count();
    out.push(format!(
        "images: {} × {} px; {} board images, {stripes} with a stripe image",
        m.width,
        m.height,
        s.poses.len()
    ));
    let flange: Vec<_> = s
        .poses
        .iter()
        .filter_map(|p| match p.robot {
            Some(RobotPose::Flange(t)) => Some(t.translation.vector),
            _ => None,
        })
        .collect();
    let span_mm = flange
        .iter()
        .flat_map(|a| flange.iter().map(move |b| (a - b).norm()))
        .fold(0.0f64, f64::max);
    if !flange.is_empty() {
        out.push(format!("flange positions span {span_mm:.1} mm"));
        if span_mm < 10.0 {
            out.push(format!(
                "warning: the flange positions span only {span_mm:.3} mm: if the controller wrote metres, name the columns x_m,y_m,z_m (docs/session-format.md, \"Robot columns\")"
            ));
        }
    }
    out
}

/// How many board images the circles stage (at its defaults) finds and labels the grid in,
/// and why each other one fails: what a calibration would have to work with.
pub fn usable_views(s: &Session) -> Vec<String> {
    use rayon::prelude::*;
    let params = robocal_stages::circles::Params::default();
    let (w, h) = (s.meta.width, s.meta.height);
    let found: Vec<Result<usize, String>> = s
        .poses
        .par_iter()
        .map(|p| {
            let d = robocal_core::decode::decode(&p.board_image, w, h, &Default::default())
                .map_err(|e| e.to_string())?;
            robocal_stages::circles::detect(&d.image, &s.meta.target, &params).map(|c| c.len())
        })
        .collect();
    let usable = found.iter().filter(|r| r.is_ok()).count();
    let mut out = vec![format!(
        "views: the grid found and labelled in {usable} of {} board images (circles stage, default parameters)",
        s.poses.len()
    )];
    for (p, r) in s.poses.iter().zip(&found) {
        if let Err(why) = r {
            out.push(format!(
                "pose {} ({}): {why}",
                p.index,
                p.board_image.display()
            ));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rct() -> Session {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../datasets/real/rct-circlegrid-10x10");
        Session::read(&dir).expect("the real rct session reads")
    }

    #[test]
    fn conventions_name_the_layout_and_the_target() {
        let lines = conventions(&rct());
        assert_eq!(lines[0], "format: robocal-session/1");
        assert!(
            lines[1].contains("millimetres") && lines[1].contains("quaternion"),
            "{lines:?}"
        );
        assert!(
            lines[2].starts_with("target: 10 × 10 circles, pitch 25.4 mm"),
            "{lines:?}"
        );
        assert_eq!(
            lines.last().map(String::as_str),
            Some("flange positions span 1033.9 mm")
        );
    }

    /// Every board image of the real rct session is usable; a broken one is named with why.
    #[test]
    fn usable_views_are_counted_and_the_others_named() {
        let s = rct();
        let lines = usable_views(&s);
        assert_eq!(
            lines[0],
            "views: the grid found and labelled in 15 of 15 board images (circles stage, default parameters)"
        );
        let tmp = tempfile::tempdir().expect("tmp");
        let dir = tmp.path().join("rct");
        let copy = |from: &std::path::Path, to: &std::path::Path| {
            std::fs::create_dir_all(to).expect("mkdir");
            for e in std::fs::read_dir(from).expect("dir").flatten() {
                if e.path().is_file() {
                    std::fs::copy(e.path(), to.join(e.file_name())).expect("copy");
                }
            }
        };
        copy(&s.dir, &dir);
        copy(&s.dir.join("board"), &dir.join("board"));
        let first = &s.poses[0].board_image;
        let name = first.file_name().expect("name");
        std::fs::write(dir.join("board").join(name), b"not a png").expect("write");
        let lines = usable_views(&Session::read(&dir).expect("reads"));
        assert!(lines[0].contains("in 14 of 15"), "{lines:?}");
        assert!(lines[1].starts_with("pose 0 ("), "{lines:?}");
    }

    /// Metres written under `x_mm`: the positions span about a metre in millimetres' place.
    #[test]
    fn metres_written_as_millimetres_are_warned_of() {
        let mut s = rct();
        for p in &mut s.poses {
            if let Some(RobotPose::Flange(t)) = &mut p.robot {
                t.translation.vector /= 1000.0;
            }
        }
        let lines = conventions(&s);
        assert!(
            lines
                .iter()
                .any(|l| l.starts_with("warning: the flange positions span only 1.034 mm")),
            "{lines:?}"
        );
    }
}
