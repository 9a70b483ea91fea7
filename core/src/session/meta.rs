//! session.yaml: metadata, robot model, target geometry, reference artefact.

use std::path::Path;

use super::yaml::{Checker, Fields, Node};
use super::{Markers, Polarity, Reference, Robot, SessionMeta, Target, Timestamp};
use crate::kinematics::{DhChain, DhRow};

/// The format string of version 1, which the simulator writes.
pub const SESSION_FORMAT: &str = "robocal-session/1";
/// Version 2: a superset of 1 (pose layouts, markers optional with a robot).
pub const SESSION_FORMAT_2: &str = "robocal-session/2";

const TOP_KEYS: &[&str] = &[
    "format",
    "session_id",
    "recorded_at",
    "station",
    "sensor",
    "camera",
    "robot",
    "target",
    "reference",
];

/// Checks a parsed session.yaml; every problem goes to the checker.
pub fn check(c: &mut Checker, root: &Node) -> Option<SessionMeta> {
    let f = c.fields(
        root,
        "",
        TOP_KEYS,
        &[
            "format",
            "session_id",
            "recorded_at",
            "station",
            "sensor",
            "camera",
            "target",
        ],
    )?;
    let format = f.get("format").and_then(|n| c.string(n, "format"));
    let format_version = match (&format, f.get("format")) {
        (Some(fmt), _) if fmt == SESSION_FORMAT => Some(1),
        (Some(fmt), _) if fmt == SESSION_FORMAT_2 => Some(2),
        (Some(fmt), Some(n)) => {
            c.error(
                n,
                format!(
                    "`format` must be `{SESSION_FORMAT}` or `{SESSION_FORMAT_2}`, found `{fmt}`"
                ),
            );
            None
        }
        _ => None,
    };
    let session_id = f.get("session_id").and_then(|n| {
        let id = c.string(n, "session_id")?;
        if id.is_empty()
            || !id
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'))
        {
            c.error(
                n,
                format!("`session_id` must match [A-Za-z0-9._-]+, found `{id}`"),
            );
            return None;
        }
        Some(id)
    });
    let recorded_at = f.get("recorded_at").and_then(|n| {
        let text = c.string(n, "recorded_at")?;
        Timestamp::parse(&text)
            .map_err(|e| c.error(n, format!("`recorded_at`: {e}")))
            .ok()
    });
    let station = non_empty(c, &f, "station");
    let sensor = non_empty(c, &f, "sensor");
    let camera = f.get("camera").and_then(|n| {
        let cf = c.fields(n, "camera.", &["width", "height"], &["width", "height"])?;
        let w = cf.get("width").and_then(|n| pixels(c, n, "camera.width"));
        let h = cf.get("height").and_then(|n| pixels(c, n, "camera.height"));
        Some((w?, h?))
    });
    let robot = match f.get("robot") {
        Some(n) => check_robot(c, n, "robot.", false).map(Some),
        None => Some(None),
    };
    // Markers are required whenever a `robot` block is written, valid or not.
    let has_robot = f.get("robot").is_some();
    // robocal-session/1 requires markers with a robot; /2 resolves the grid's symmetry from
    // the robot when they are absent (docs/session-format.md, "target").
    let markers_required = has_robot && format_version == Some(1);
    let target = f
        .get("target")
        .and_then(|n| check_target(c, n, markers_required));
    let reference = match f.get("reference") {
        Some(n) => check_reference(c, n).map(Some),
        None => Some(None),
    };
    let ((width, height), robot, target, reference) = (camera?, robot?, target?, reference?);
    Some(SessionMeta {
        format_version: format_version?,
        session_id: session_id?,
        recorded_at: recorded_at?,
        station: station?,
        sensor: sensor?,
        width,
        height,
        robot,
        target,
        reference,
    })
}

fn non_empty(c: &mut Checker, f: &Fields, key: &str) -> Option<String> {
    let n = f.get(key)?;
    let s = c.string(n, key)?;
    if s.trim().is_empty() {
        c.error(n, format!("`{key}` must not be empty"));
        return None;
    }
    Some(s)
}

fn pixels(c: &mut Checker, n: &Node, key: &str) -> Option<u32> {
    let v = c.integer(n, key)?;
    match u32::try_from(v) {
        Ok(v) if v > 0 && v <= 65_535 => Some(v),
        _ => {
            c.error(
                n,
                format!("`{key}` must be between 1 and 65535 pixels, found {v}"),
            );
            None
        }
    }
}

/// The `robot` block (also the whole of a robot file under `configs/robots/`). With
/// `require_dh`, a missing `dh` is an error.
pub fn check_robot(c: &mut Checker, n: &Node, path: &str, require_dh: bool) -> Option<Robot> {
    let required: &[&str] = if require_dh { &["dh"] } else { &[] };
    let f = c.fields(n, path, &["model", "dh"], required)?;
    let model = match f.get("model") {
        Some(m) => Some(c.string(m, &format!("{path}model"))?),
        None => None,
    };
    let dh = match f.get("dh") {
        Some(d) => Some(check_dh(c, d, &format!("{path}dh"))?),
        None => None,
    };
    Some(Robot { model, dh })
}

fn check_dh(c: &mut Checker, n: &Node, key: &str) -> Option<DhChain> {
    let rows = c.seq(n, key)?;
    if rows.len() != 6 {
        c.error(
            n,
            format!("`{key}` must have exactly 6 rows, found {}", rows.len()),
        );
        return None;
    }
    let mut out = Vec::with_capacity(6);
    for (i, row) in rows.iter().enumerate() {
        let p = format!("{key}[{i}].");
        let keys = ["theta0_deg", "alpha_deg", "a_mm", "d_mm"];
        let Some(f) = c.fields(row, &p, &keys, &keys) else {
            continue;
        };
        let mut vals = [0.0; 4];
        let mut ok = true;
        for (slot, k) in vals.iter_mut().zip(keys) {
            match f.get(k).and_then(|v| c.number(v, &format!("{p}{k}"))) {
                Some(x) => *slot = x,
                None => ok = false,
            }
        }
        if ok {
            out.push(DhRow {
                theta0_deg: vals[0],
                alpha_deg: vals[1],
                a_mm: vals[2],
                d_mm: vals[3],
            });
        }
    }
    let rows: [DhRow; 6] = out.try_into().ok()?;
    Some(DhChain { rows })
}

fn check_target(c: &mut Checker, n: &Node, markers_required: bool) -> Option<Target> {
    let keys = [
        "rows",
        "cols",
        "pitch_mm",
        "diameter_mm",
        "markers",
        "polarity",
    ];
    let f = c.fields(
        n,
        "target.",
        &keys,
        &["rows", "cols", "pitch_mm", "diameter_mm", "polarity"],
    )?;
    let mut dim = |key: &str| {
        let node = f.get(key)?;
        let v = c.integer(node, &format!("target.{key}"))?;
        if !(3..=1000).contains(&v) {
            c.error(
                node,
                format!("`target.{key}` must be between 3 and 1000, found {v}"),
            );
            return None;
        }
        u32::try_from(v).ok()
    };
    let rows = dim("rows");
    let cols = dim("cols");
    let pitch = f
        .get("pitch_mm")
        .and_then(|p| c.positive(p, "target.pitch_mm"));
    let diameter = f
        .get("diameter_mm")
        .and_then(|d| c.positive(d, "target.diameter_mm"));
    let polarity = f.get("polarity").and_then(|p| match c.string(p, "target.polarity")?.as_str() {
        "dark_on_light" => Some(Polarity::DarkOnLight),
        "light_on_dark" => Some(Polarity::LightOnDark),
        other => {
            c.error(p, format!("`target.polarity` must be `dark_on_light` or `light_on_dark`, found `{other}`"));
            None
        }
    });
    let markers = match f.get("markers") {
        Some(m) => Some(check_markers(c, m, rows?, cols?, diameter?)?),
        None => {
            if markers_required {
                c.error(
                    f.node(),
                    "missing required key `target.markers` (robocal-session/1 requires it when the session has a robot; /2 does not)",
                );
                return None;
            }
            None
        }
    };
    Some(Target {
        rows: rows?,
        cols: cols?,
        pitch_mm: pitch?,
        diameter_mm: diameter?,
        markers,
        polarity: polarity?,
    })
}

fn check_markers(
    c: &mut Checker,
    n: &Node,
    rows: u32,
    cols: u32,
    diameter: f64,
) -> Option<Markers> {
    let f = c.fields(
        n,
        "target.markers.",
        &["cells", "diameter_mm"],
        &["cells", "diameter_mm"],
    )?;
    let md = f
        .get("diameter_mm")
        .and_then(|d| c.positive(d, "target.markers.diameter_mm"));
    if let (Some(md), Some(node)) = (md, f.get("diameter_mm"))
        && md <= diameter
    {
        c.error(node, format!("`target.markers.diameter_mm` ({md}) must be larger than `target.diameter_mm` ({diameter})"));
    }
    let cells_node = f.get("cells")?;
    let items = c.seq(cells_node, "target.markers.cells")?;
    let mut cells: Vec<[u32; 2]> = Vec::new();
    let mut ok = true;
    for item in items {
        let Some(rc) = c.seq(item, "target.markers.cells[]") else {
            ok = false;
            continue;
        };
        let [row_node, col_node] = rc else {
            c.error(
                item,
                format!("a marker cell is [row, col], found {} numbers", rc.len()),
            );
            ok = false;
            continue;
        };
        let (Some(r), Some(col)) = (c.integer(row_node, "row"), c.integer(col_node, "col")) else {
            ok = false;
            continue;
        };
        if r >= u64::from(rows) || col >= u64::from(cols) {
            c.error(
                item,
                format!("marker cell [{r}, {col}] lies outside the {rows} × {cols} grid"),
            );
            ok = false;
            continue;
        }
        let cell = [r as u32, col as u32];
        if cells.contains(&cell) {
            c.error(item, format!("marker cell [{r}, {col}] is listed twice"));
            ok = false;
            continue;
        }
        cells.push(cell);
    }
    if !ok {
        return None;
    }
    if let Some(why) = symmetry_problem(&cells, rows, cols) {
        c.error(cells_node, why);
        return None;
    }
    Some(Markers {
        cells,
        diameter_mm: md?,
    })
}

/// Why a marker set fails to fix the grid's orientation, if it does.
pub fn symmetry_problem(cells: &[[u32; 2]], rows: u32, cols: u32) -> Option<String> {
    let maps_onto_itself =
        |f: &dyn Fn([u32; 2]) -> [u32; 2]| cells.iter().all(|&c| cells.contains(&f(c)));
    if cells.is_empty() {
        return Some(
            "`target.markers.cells` is empty; markers must break the grid's rotational symmetry"
                .into(),
        );
    }
    if maps_onto_itself(&|[r, c]| [rows - 1 - r, cols - 1 - c]) {
        return Some("the marker cells are symmetric under a 180° rotation of the grid, so they cannot fix its orientation".into());
    }
    if rows == cols && maps_onto_itself(&|[r, c]| [c, rows - 1 - r]) {
        return Some("the marker cells are symmetric under a 90° rotation of the square grid, so they cannot fix its orientation".into());
    }
    None
}

fn check_reference(c: &mut Checker, n: &Node) -> Option<Reference> {
    let keys = ["kind", "diameter_mm", "uncertainty_mm", "source"];
    let f = c.fields(
        n,
        "reference.",
        &keys,
        &["kind", "diameter_mm", "uncertainty_mm"],
    )?;
    let kind_ok = f.get("kind").and_then(|k| {
        let kind = c.string(k, "reference.kind")?;
        if kind != "sphere" {
            c.error(
                k,
                format!("`reference.kind` must be `sphere`, found `{kind}`"),
            );
            return None;
        }
        Some(())
    });
    let diameter = f
        .get("diameter_mm")
        .and_then(|d| c.positive(d, "reference.diameter_mm"));
    let uncertainty = f.get("uncertainty_mm").and_then(|u| {
        let x = c.number(u, "reference.uncertainty_mm")?;
        if x < 0.0 {
            c.error(
                u,
                format!("`reference.uncertainty_mm` must not be negative, found {x}"),
            );
            return None;
        }
        Some(x)
    });
    let source = match f.get("source") {
        Some(s) => Some(c.string(s, "reference.source")?),
        None => None,
    };
    kind_ok?;
    Some(Reference {
        diameter_mm: diameter?,
        uncertainty_mm: uncertainty?,
        source,
    })
}

/// Reads a robot description file (`configs/robots/*.yaml`): `model` and a six-row `dh` table
/// in the session format's convention.
pub fn read_robot_file(path: &Path) -> crate::Result<Robot> {
    let text = std::fs::read_to_string(path).map_err(|e| crate::Error::io(path, e))?;
    parse_robot(path, &text)
}

/// Parses the text of a robot description file; `path` names it in errors.
pub fn parse_robot(path: &Path, text: &str) -> crate::Result<Robot> {
    let mut diags = Vec::new();
    let robot = super::yaml::parse_file(path, text, &mut diags).and_then(|root| {
        let mut c = Checker::new(path);
        let r = check_robot(&mut c, &root, "", true);
        diags.extend(c.diagnostics);
        r
    });
    match robot {
        Some(r) if diags.is_empty() => Ok(r),
        _ => Err(crate::Error::Invalid(crate::Diagnostics(diags))),
    }
}
