//! docs/pipeline.md shows the `crop` stage and its registry line as they are in the code.

/// The fenced block that follows `marker` in `doc`.
fn block_after<'a>(doc: &'a str, marker: &str) -> &'a str {
    let at = doc.find(marker).expect("the marker is in the doc") + marker.len();
    let rest = &doc[at..];
    let start = rest.find("```rust\n").expect("a rust block") + "```rust\n".len();
    let end = rest[start..].find("```").expect("the block ends");
    &rest[start..start + end]
}

#[test]
fn docs_pipeline_md_holds_the_crop_stage_as_it_is() {
    let doc = include_str!("../../docs/pipeline.md");
    assert_eq!(
        block_after(doc, "<!-- stages/src/crop.rs -->"),
        include_str!("../src/crop.rs"),
        "docs/pipeline.md's example stage differs from stages/src/crop.rs: copy the file into the doc"
    );
    let registry = include_str!("../src/registry.rs");
    let line = "    info::<crop::Crop>(),\n";
    assert!(doc.contains(line) && registry.contains(line));
}
