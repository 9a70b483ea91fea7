//! Every registered stage kind runs on values of its declared port types, and gives values of
//! its declared output types: the registry's port lists are the stages' own.

use std::collections::BTreeMap;

use robocal::dag::Source;
use robocal_core::session::Session;
use robocal_stages::registry::KINDS;
use robocal_stages::stage::Ctx;
use robocal_stages::vocab::{SOURCE, TYPES, Value};

#[test]
fn every_registered_kind_runs_on_values_of_its_declared_types() {
    // The first session of the shared archive (`YYYY-MM-DD/<session_id>/`).
    let first = |d: &std::path::Path| {
        std::fs::read_dir(d)
            .expect("a directory")
            .flatten()
            .map(|e| e.path())
            .min()
            .expect("an entry")
    };
    let dir = first(&first(crate::pipeline::archive()));
    let session = Session::read(&dir).expect("reads");
    let (_, plan) = robocal::calibrate::plan(None, &Default::default()).expect("plans");
    let out = robocal::exec::execute(&plan, &session);
    assert!(out.failures.is_empty(), "{:?}", out.failures);
    // A value of every port type the nightly graph makes, the session's own first.
    let mut pool: BTreeMap<&str, Value> = BTreeMap::new();
    for (p, port) in SOURCE.iter().enumerate() {
        if let Some(v) = out.value(Source::Session(p)) {
            pool.entry(port.ty).or_insert_with(|| v.clone());
        }
    }
    for node in &plan.nodes {
        for port in node.info.outputs {
            if let Some(v) = out.output(&plan, &node.id, port.name) {
                pool.entry(port.ty).or_insert_with(|| v.clone());
            }
        }
    }
    for ty in TYPES {
        assert!(pool.contains_key(ty), "the nightly graph makes no {ty}");
    }
    for kind in KINDS {
        let inputs: Vec<Option<&Value>> = kind.inputs.iter().map(|p| pool.get(p.ty)).collect();
        // `external` needs a command: one that cannot start, which must fail as a command.
        let params = if kind.kind == "external" {
            serde_json::json!({"command": ["/nonexistent/robocal-test-command"]})
        } else {
            serde_json::Value::Null
        };
        let ctx = Ctx {
            session: &session,
            readers: 1,
        };
        match (kind.run)(&ctx, &params, &inputs) {
            Ok(values) => {
                let got: Vec<&str> = values.iter().map(Value::type_name).collect();
                let declared: Vec<&str> = kind.outputs.iter().map(|p| p.ty).collect();
                assert_eq!(got, declared, "{}: outputs", kind.kind);
            }
            Err(robocal_stages::Error::External { reason, .. }) if kind.kind == "external" => {
                assert!(reason.contains("cannot start"), "{reason}");
            }
            Err(e) => panic!("{} on values of its port types: {e}", kind.kind),
        }
    }
}
