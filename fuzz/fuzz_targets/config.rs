//! The pipeline configuration loader and the graph check on arbitrary YAML: a plan or every
//! problem at its line and column, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let file = std::path::Path::new("/nonexistent/fuzz.yaml");
    if let Ok(loaded) = robocal::config::load_text(file, text, &|_| Some("x".into())) {
        let _ = robocal::dag::plan(&loaded);
    }
});
