//! The robustness matrix at CI size: every simulator variation on one preset or the other, and
//! issue 29's wide cell (light-on-dark, dim ambient light, the stripe off the board) over two
//! seeds. Small sessions (6 poses, 8 scan frames) and one seed per variation cannot show that
//! a case is at its bound (an RMS over one seed is one draw); they do show that no case gives
//! a wrong answer that passes the gates, and that the wide cell calibrates. The full matrix,
//! with the bound, is `robocal evaluate --matrix --seeds 8` (docs/calibration.md).

use robocal::robustness::{Case, ISSUE_29, Outcome, Row, Size, run};
use robocal_datasets::variation::VARIATIONS;

use crate::pipeline::nightly;

fn case(preset: &str, variations: &[robocal_datasets::variation::Variation]) -> Case {
    Case {
        preset: preset.into(),
        variations: variations.to_vec(),
    }
}

fn matrix(cases: &[Case], seeds: u64) -> Vec<Row> {
    let loaded = robocal::config::load(&nightly()).expect("nightly.yaml loads");
    let plan = robocal::dag::plan(&loaded).expect("nightly.yaml plans");
    let tmp = tempfile::tempdir().expect("tmp");
    let size = Size {
        seeds,
        first_seed: 11,
        poses: 6,
        scan_frames: 8,
    };
    run(cases, size, &plan, tmp.path(), false)
}

#[test]
fn no_variation_gives_a_wrong_answer_and_the_wide_cell_of_issue_29_calibrates() {
    // Each variation on one preset, alternating, so that both see half of them.
    let cases: Vec<Case> = VARIATIONS
        .iter()
        .enumerate()
        .map(|(i, v)| case(["paper", "wide"][i % 2], std::slice::from_ref(v)))
        .collect();
    let rows = matrix(&cases, 1);
    let wide = matrix(&[case("wide", ISSUE_29)], 2);
    let table = robocal::robustness::markdown(&[rows.clone(), wide.clone()].concat());
    eprintln!("{table}");
    for row in rows.iter().chain(&wide) {
        let s = row.summary();
        assert!(
            s.honest(),
            "{} {}: an answer outside {} reported sds, or a session the matrix could not run:\n{table}",
            row.case.preset,
            row.case.label(),
            robocal::robustness::MAX_SDS
        );
        // A refusal names its stage and says why.
        for o in row.outcomes.iter().flatten() {
            if let Outcome::Refused { stage, reason } = o {
                assert!(!stage.is_empty() && reason.len() > 20, "{stage}: {reason}");
            }
        }
    }
    for row in &wide {
        let s = row.summary();
        assert_eq!(
            s.refused,
            0,
            "wide {}: refused ({:?})\n{table}",
            row.case.label(),
            s.refusal
        );
    }
}
