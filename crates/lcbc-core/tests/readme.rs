//! The README's Rust example is `examples/readme.rs` (which `cargo test`
//! builds), word for word apart from the example's `//!` header.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

#[test]
fn the_readme_shows_the_example_that_compiles() {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");
    let readme = std::fs::read_to_string(format!("{root}/README.md")).unwrap();
    let rust = readme
        .split("\n## Rust\n")
        .nth(1)
        .expect("README has a Rust section");
    let block = rust
        .split("```rust\n")
        .nth(1)
        .and_then(|b| b.split("\n```").next())
        .expect("the Rust section has a rust block");
    let example =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/examples/readme.rs"))
            .unwrap();
    let body: Vec<&str> = example.lines().filter(|l| !l.starts_with("//!")).collect();
    assert_eq!(
        block.trim(),
        body.join("\n").trim(),
        "README.md's Rust block != examples/readme.rs"
    );
    assert!(
        !block.contains(")?;"),
        "print errors with Display, not `?` in main"
    );
}
