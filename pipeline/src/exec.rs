//! The executor: one session through a planned graph. `robocal run` calls it for every session
//! of an archive, `robocal calibrate` and `robocal evaluate` for one; there is no other order
//! of stages anywhere.
//!
//! The nodes run in the plan's order, each with the values on its input ports. A node whose
//! required input is absent does not run, and its outputs are absent in turn. The first failing
//! node (an error, or a panic, caught) is the session's failure and ends its run: nothing
//! after it runs, so one cause gives one failure, not one per stage that shares the input;
//! what the nodes before it produced still stands.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::time::Instant;

use robocal_core::session::Session;
use robocal_stages::stage::Ctx;
use robocal_stages::vocab::{Source as SessionSource, Value, source_values};

use crate::dag::{Plan, Source};
pub use crate::tables::failures::Failure;

/// What one session's run produced.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// The session's own values, in the order of [`robocal_stages::vocab::SOURCE`].
    source: Vec<Option<Value>>,
    /// Every node's outputs, by node index (`None` where it did not run).
    values: Vec<Vec<Option<Value>>>,
    /// The failing node, if one failed.
    pub failures: Vec<Failure>,
    /// Seconds per node that ran, in the order they ran.
    pub seconds: Vec<(String, f64)>,
}

impl Outcome {
    /// The value at `source`, when it was produced.
    pub fn value(&self, source: Source) -> Option<&Value> {
        match source {
            Source::Session(p) => self.source.get(p).and_then(Option::as_ref),
            Source::Node { node, port } => self
                .values
                .get(node)
                .and_then(|v| v.get(port))
                .and_then(Option::as_ref),
        }
    }

    /// Output `port` of the node `id` of the plan, when it was produced.
    pub fn output(&self, plan: &Plan, id: &str, port: &str) -> Option<&Value> {
        let node = plan.nodes.iter().position(|n| n.id == id)?;
        let port = plan.nodes[node]
            .info
            .outputs
            .iter()
            .position(|p| p.name == port)?;
        self.value(Source::Node { node, port })
    }

    /// The value a table of the plan is written from, when it was produced.
    pub fn table_value(&self, plan: &Plan, table: &str) -> Option<&Value> {
        plan.table(table).and_then(|s| self.value(s))
    }
}

/// Runs the plan's nodes on `session`, in order.
pub fn execute(plan: &Plan, session: &Session) -> Outcome {
    let mut out = Outcome {
        source: source_values(SessionSource::of(session)),
        values: vec![Vec::new(); plan.nodes.len()],
        failures: Vec::new(),
        seconds: Vec::new(),
    };
    for &k in &plan.order {
        let node = &plan.nodes[k];
        let absent = vec![None; node.info.outputs.len()];
        let inputs: Vec<Option<&Value>> = node
            .inputs
            .iter()
            .map(|s| s.and_then(|s| out.value(s)))
            .collect();
        let runnable = node
            .info
            .inputs
            .iter()
            .zip(&inputs)
            .all(|(p, v)| p.optional || v.is_some());
        if !runnable || !out.failures.is_empty() {
            out.values[k] = absent;
            continue;
        }
        let ctx = Ctx {
            session,
            readers: plan.readers(k),
        };
        let t0 = Instant::now();
        let result = catch_unwind(AssertUnwindSafe(|| {
            (node.info.run)(&ctx, &node.params, &inputs)
        }));
        out.seconds
            .push((node.id.clone(), t0.elapsed().as_secs_f64()));
        let failure = |error: String, file: Option<String>| Failure {
            stage: node.id.clone(),
            error,
            file,
            pose: None,
        };
        out.values[k] = match result {
            Ok(Ok(outs)) => outs.into_iter().map(Some).collect(),
            Ok(Err(e)) => {
                out.failures.push(failure(
                    e.to_string(),
                    e.file().map(|p| p.display().to_string()),
                ));
                absent
            }
            Err(panic) => {
                let what = panic
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_else(|| "unknown".into());
                out.failures.push(failure(
                    format!("internal error (a bug in robocal, please report it): {what}"),
                    None,
                ));
                absent
            }
        };
    }
    out
}
