//! The files shipped under configs/ are valid.

use robocal_acceptance::repo_root;
use robocal_core::session::read_robot_file;
use robocal_datasets::scenario::Scenario;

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
    // docs/session-format.md's example, which is the paper's Table 1.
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

/// Every error of a config, `line:column: message`, from loading and planning it.
fn errors_of(text: &str) -> (Vec<String>, Vec<String>) {
    let dir = tempfile::tempdir().expect("tmp");
    let f = dir.path().join("c.yaml");
    std::fs::write(&f, text).expect("write");
    let short = |d: &robocal_core::Diagnostic| {
        format!(
            "{}:{}: {}",
            d.line.unwrap_or(0),
            d.column.unwrap_or(0),
            d.message
        )
    };
    match robocal::config::load_with(&f, &|_| None) {
        Err(d) => (d.0.iter().map(short).collect(), Vec::new()),
        Ok(loaded) => match robocal::dag::plan(&loaded) {
            Ok(p) => (Vec::new(), p.warnings.iter().map(short).collect()),
            Err(i) => (
                i.errors.0.iter().map(short).collect(),
                i.warnings.iter().map(short).collect(),
            ),
        },
    }
}

const HEAD: &str = "format: robocal-pipeline/1\narchive: a\nout: o\n";

#[test]
fn shipped_configs_are_valid_and_explained() {
    for name in ["nightly.yaml", "bench.yaml"] {
        let text = std::fs::read_to_string(repo_root().join("configs").join(name)).expect(name);
        let (errors, warnings) = errors_of(&text);
        assert!(
            errors.is_empty() && warnings.is_empty(),
            "{name}: {errors:?} {warnings:?}"
        );
        let path = repo_root().join("configs").join(name);
        assert_eq!(
            crate::robocal(&["validate", path.to_str().expect("utf-8")]),
            std::process::ExitCode::SUCCESS
        );
    }
    let loaded = robocal::config::load(&repo_root().join("configs/nightly.yaml")).expect("loads");
    let plan = robocal::dag::plan(&loaded).expect("plans");
    let text = robocal::dag::explain(&plan);
    assert!(text.contains("refine (joint_refine)"), "{text}");
    assert!(
        text.contains("points : PointCloud <- cloud.points"),
        "{text}"
    );
    let dot = robocal::dag::dot(&plan);
    assert!(
        dot.starts_with("digraph robocal {") && dot.contains("\"cloud\" -> \"sphere\""),
        "{dot}"
    );
    // The schema in configs/ is the one the code generates (`robocal schema --out …`).
    let shipped: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(repo_root().join("configs/robocal-pipeline.schema.json"))
            .expect("schema file"),
    )
    .expect("json");
    assert!(
        shipped == robocal::cli::schema::schema(),
        "configs/robocal-pipeline.schema.json is stale: run `robocal schema --out configs/robocal-pipeline.schema.json`"
    );
}

#[test]
fn each_validation_error_class_has_its_message() {
    // Unknown keys, at every level.
    let (e, _) = errors_of(&format!(
        "{HEAD}paralelism: 2\nstages:\n  - {{id: b, kind: decode, inputs: {{path: session.board_images}}, param: {{}}}}\n"
    ));
    assert_eq!(
        e,
        [
            "4:1: unknown key `paralelism`; expected one of `format`, `archive`, `out`, `stages`, `tables`, `parallelism`, `incremental`, `drift`",
            "6:65: unknown key `stages[0].param`; expected one of `id`, `kind`, `inputs`, `params`",
        ]
    );
    // An unknown kind lists the known ones.
    let (e, _) = errors_of(&format!("{HEAD}stages:\n  - {{id: d, kind: circle}}\n"));
    assert_eq!(
        e,
        [
            "5:19: node `d`: unknown stage kind `circle`; known kinds: decode, circles, stripe, intrinsics, extrinsics, laser_plane, handeye, joint_refine, cloud, crop, sphere_fit, external"
        ]
    );
    // An input that resolves to nothing names the node, and what exists.
    let (e, _) = errors_of(&format!(
        "{HEAD}stages:\n  - {{id: b, kind: decode, inputs: {{path: session.boards}}}}\n"
    ));
    assert_eq!(
        e,
        [
            "5:42: node `b` input `path`: `session.boards` resolves to nothing; outputs that exist: session.board_images, session.stripe_images, session.scan_images, session.robot, session.scan_robot, b.image"
        ]
    );
    // A port of the wrong type.
    let (e, _) = errors_of(&format!(
        "{HEAD}stages:\n  - {{id: b, kind: decode, inputs: {{path: session.board_images}}}}\n  - {{id: d, kind: circles, inputs: {{image: session.board_images}}}}\n"
    ));
    assert_eq!(
        e,
        ["6:44: node `d` input `image` wants Images, but `session.board_images` is ImagePaths"]
    );
    // A cycle, as its chain.
    let (e, _) = errors_of(&format!(
        "{HEAD}stages:\n  - {{id: a, kind: sphere_fit, inputs: {{points: c.points}}}}\n  - {{id: c, kind: external, inputs: {{points: e.points}}, params: {{command: [cat]}}}}\n  - {{id: e, kind: external, inputs: {{points: c.points}}, params: {{command: [cat]}}}}\n"
    ));
    assert_eq!(e, ["6:10: cycle: c -> e -> c"]);
    // Bad params, at the value.
    let (e, _) = errors_of(&format!(
        "{HEAD}stages:\n  - id: b\n    kind: decode\n    inputs: {{path: session.board_images}}\n  - id: d\n    kind: circles\n    inputs: {{image: b.image}}\n    params:\n      threshold: high\n"
    ));
    assert_eq!(
        e,
        [
            "12:18: node `d` (circles): `params.threshold`: invalid type: string \"high\", expected f64"
        ]
    );
    // A required input left out, and an input port the kind does not have.
    let (e, _) = errors_of(&format!(
        "{HEAD}stages:\n  - {{id: b, kind: decode, inputs: {{pth: session.board_images}}}}\n"
    ));
    assert_eq!(
        e,
        [
            "5:36: node `b` (decode) has no input `pth`; its inputs: path",
            "5:10: node `b` (decode): required input `path` (ImagePaths) is not connected",
        ]
    );
    // Every error at once: an unknown kind, a dangling input and bad params in one file.
    let (e, _) = errors_of(&format!(
        "{HEAD}stages:\n  - {{id: x, kind: nope}}\n  - {{id: b, kind: decode, inputs: {{path: session.nothing}}}}\n  - {{id: d, kind: circles, inputs: {{image: b.image}}, params: {{max_seeds: -1}}}}\n"
    ));
    assert_eq!(e.len(), 3, "{e:?}");
    // Warnings are apart and do not invalidate: an output nobody reads.
    let (e, w) = errors_of(&format!(
        "{HEAD}stages:\n  - {{id: b, kind: decode, inputs: {{path: session.board_images}}}}\n"
    ));
    assert!(e.is_empty(), "{e:?}");
    assert_eq!(
        w,
        ["5:10: output `b.image` (Images) is read by no node and no table"]
    );
    // The command's exit status on an invalid config: 78.
    let dir = tempfile::tempdir().expect("tmp");
    let f = dir.path().join("bad.yaml");
    std::fs::write(&f, format!("{HEAD}stages:\n  - {{id: d, kind: circle}}\n")).expect("write");
    assert_eq!(
        crate::robocal(&["validate", f.to_str().expect("utf-8")]),
        std::process::ExitCode::from(78)
    );
}

/// The scheduling files in deploy/: each parses, runs `robocal run` on the nightly config,
/// and the cluster ones shard through the environment robocal reads.
#[test]
fn deploy_files_parse_and_run_the_nightly_config() {
    use robocal_core::session::yaml::{Node, Value, parse};
    let deploy = repo_root().join("deploy");
    let read =
        |p: &str| std::fs::read_to_string(deploy.join(p)).unwrap_or_else(|e| panic!("{p}: {e}"));
    // systemd: INI sections and keys; `systemd-analyze verify` where the machine has it.
    let ini = |text: &str| -> Vec<(String, String, String)> {
        let mut section = String::new();
        let mut out = Vec::new();
        for (n, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            if let Some(s) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
                section = s.to_string();
                continue;
            }
            let (k, v) = line
                .split_once('=')
                .unwrap_or_else(|| panic!("line {}: {line}", n + 1));
            assert!(
                !section.is_empty(),
                "line {}: a key before any section",
                n + 1
            );
            out.push((section.clone(), k.to_string(), v.to_string()));
        }
        out
    };
    let service = read("systemd/robocal-nightly.service");
    let keys = ini(&service);
    let exec = keys
        .iter()
        .find(|(s, k, _)| s == "Service" && k == "ExecStart")
        .map(|(_, _, v)| v.clone())
        .expect("ExecStart");
    assert!(
        exec.contains("robocal run") && exec.contains("configs/nightly.yaml"),
        "{exec}"
    );
    assert!(
        keys.iter()
            .any(|(s, k, v)| s == "Service" && k == "SuccessExitStatus" && v == "1")
    );
    let timer = read("systemd/robocal-nightly.timer");
    let tkeys = ini(&timer);
    assert!(
        tkeys
            .iter()
            .any(|(s, k, _)| s == "Timer" && k == "OnCalendar")
    );
    assert!(
        tkeys
            .iter()
            .any(|(s, k, v)| s == "Timer" && k == "Unit" && v == "robocal-nightly.service")
    );
    if let Ok(o) = std::process::Command::new("systemd-analyze")
        .arg("--version")
        .output()
        && o.status.success()
    {
        let dir = tempfile::tempdir().expect("tmp");
        // The unit as installed, with a program and a user this machine has.
        let unit = service
            .replace("/opt/robocal/bin/robocal", "/bin/true")
            .replace("User=robocal", "User=root")
            .replace("Group=robocal", "Group=root");
        std::fs::write(dir.path().join("robocal-nightly.service"), unit).expect("write");
        std::fs::write(dir.path().join("robocal-nightly.timer"), &timer).expect("write");
        let o = std::process::Command::new("systemd-analyze")
            .arg("verify")
            .arg("--man=no")
            .arg(dir.path().join("robocal-nightly.service"))
            .arg(dir.path().join("robocal-nightly.timer"))
            .output()
            .expect("systemd-analyze");
        assert!(
            o.status.success() && o.stderr.is_empty(),
            "systemd-analyze verify: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    // cron: five time fields in range, then the command.
    let cron = read("cron/robocal.cron");
    let lines: Vec<&str> = cron
        .lines()
        .filter(|l| !l.trim().is_empty() && !l.trim_start().starts_with('#'))
        .collect();
    assert_eq!(lines.len(), 1, "{lines:?}");
    let fields: Vec<&str> = lines[0].split_whitespace().collect();
    for (f, (lo, hi)) in fields
        .iter()
        .zip([(0, 59), (0, 23), (1, 31), (1, 12), (0, 7)])
    {
        if *f != "*" {
            let v: u32 = f.parse().unwrap_or_else(|_| panic!("cron field `{f}`"));
            assert!((lo..=hi).contains(&v), "cron field {f} out of {lo}..={hi}");
        }
    }
    assert!(
        fields[5..].join(" ").contains("robocal run"),
        "{}",
        lines[0]
    );
    // Slurm: a shell script bash accepts, an array, robocal run.
    let sbatch = deploy.join("slurm/robocal-array.sbatch");
    let o = std::process::Command::new("bash")
        .arg("-n")
        .arg(&sbatch)
        .output()
        .expect("bash");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = read("slurm/robocal-array.sbatch");
    assert!(
        text.contains("#SBATCH --array=") && text.contains("robocal run"),
        "{text}"
    );
    // Kubernetes: a CronJob of an Indexed Job whose completions equal ROBOCAL_SHARDS.
    let text = read("kubernetes/robocal-cronjob.yaml");
    let root = parse(&text).expect("YAML").expect("a document");
    fn get<'a>(n: &'a Node, path: &[&str]) -> &'a Node {
        path.iter().fold(n, |n, k| match &n.value {
            Value::Map(e) => e
                .iter()
                .find(|(key, _)| matches!(&key.value, Value::Scalar { text, .. } if text == k))
                .map(|(_, v)| v)
                .unwrap_or_else(|| panic!("no `{k}`")),
            _ => panic!("`{k}` under a non-mapping"),
        })
    }
    let scalar = |n: &Node| match &n.value {
        Value::Scalar { text, .. } => text.clone(),
        _ => panic!("not a scalar"),
    };
    assert_eq!(scalar(get(&root, &["kind"])), "CronJob");
    let job = get(&root, &["spec", "jobTemplate", "spec"]);
    assert_eq!(scalar(get(job, &["completionMode"])), "Indexed");
    let completions = scalar(get(job, &["completions"]));
    let Value::Seq(containers) = &get(job, &["template", "spec", "containers"]).value else {
        panic!("containers");
    };
    let Value::Seq(env) = &get(&containers[0], &["env"]).value else {
        panic!("env");
    };
    let shards = env
        .iter()
        .find(|e| scalar(get(e, &["name"])) == "ROBOCAL_SHARDS")
        .map(|e| scalar(get(e, &["value"])))
        .expect("ROBOCAL_SHARDS");
    assert_eq!(
        shards, completions,
        "ROBOCAL_SHARDS must equal the Job's completions"
    );
}
