//! The files shipped under configs/ are valid.

use robocal_acceptance::repo_root;
use robocal_datasets::scenario::Scenario;
use robocal_stages::session::read_robot_file;

#[test]
fn the_hp3_table_is_the_papers() {
    let robot = read_robot_file(&repo_root().join("configs/robots/motoman-hp3.yaml"))
        .expect("valid robot file");
    let dh = robot.dh.expect("dh");
    let table: Vec<[f64; 4]> = dh
        .rows
        .iter()
        .map(|r| [r.theta0_deg, r.alpha_deg, r.a_mm, r.d_mm])
        .collect();
    // SESSION_FORMAT.md's example, which is the paper's Table 1.
    assert_eq!(
        table,
        vec![
            [0.0, -90.0, 100.0, 0.0],
            [90.0, 180.0, 370.0, 0.0],
            [0.0, -90.0, 85.0, 0.0],
            [0.0, 90.0, 0.0, -380.0],
            [-180.0, 90.0, 0.0, 0.0],
            [-180.0, 180.0, 0.0, -90.0],
        ]
    );
    assert_eq!(robot.model.as_deref(), Some("MOTOMAN-HP3"));
}

#[test]
fn every_scenario_parses_and_plans() {
    let dir = repo_root().join("configs/scenarios");
    let mut n = 0;
    for e in std::fs::read_dir(&dir)
        .expect("configs/scenarios")
        .flatten()
    {
        let path = e.path();
        if path.extension().is_some_and(|x| x == "yaml") {
            let sc = Scenario::read(&path).unwrap_or_else(|e| panic!("{e}"));
            let last = sc.file.nights - 1;
            let (cell, opts) = sc.night(last).expect("last night");
            robocal_datasets::simulate::plan(&cell, &opts)
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            n += 1;
        }
    }
    assert!(n >= 4, "expected the shipped scenarios, found {n}");
}
