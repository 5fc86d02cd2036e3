//! The crate's layering (`src/lib.rs`): every module imports only from its own layer or
//! the layers below it.

use std::fs;
use std::path::{Path, PathBuf};

/// The layers from the bottom up; a top-level module's rank is its index here.
const LAYERS: [&[&str]; 10] = [
    &["sim"],
    &["defaults", "error", "files", "logs", "seeds", "tensors"],
    &["env"],
    &["nn"],
    &["policy"],
    &["data"],
    &["learn"],
    &["analysis"],
    &["experiments"],
    &["cli", "main"],
];

fn rank(module: &str) -> Option<usize> {
    LAYERS.iter().position(|layer| layer.contains(&module))
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The top-level modules a source names through `crate::`, outside comments.
fn imported_modules(source: &str) -> Vec<String> {
    let mut found = Vec::new();
    for line in source.lines() {
        let code = line.split("//").next().unwrap_or("");
        let mut rest = code;
        while let Some(at) = rest.find("crate::") {
            rest = &rest[at + "crate::".len()..];
            let name: String = rest
                .chars()
                .take_while(|c| c.is_ascii_lowercase() || *c == '_')
                .collect();
            if !name.is_empty() {
                found.push(name);
            }
        }
    }
    found
}

#[test]
fn no_module_imports_from_a_layer_above() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    assert!(files.len() > 40, "found only {} source files", files.len());
    let mut violations = Vec::new();
    let mut checked = 0;
    for file in &files {
        let relative = file.strip_prefix(&src).unwrap();
        let first = relative.components().next().unwrap().as_os_str();
        let top = first.to_str().unwrap().trim_end_matches(".rs");
        if top == "lib" {
            continue;
        }
        let own = rank(top).unwrap_or_else(|| panic!("{} is in no layer", relative.display()));
        for module in imported_modules(&fs::read_to_string(file).unwrap()) {
            let theirs = rank(&module).unwrap_or_else(|| {
                panic!("{} names an unknown crate::{module}", relative.display())
            });
            checked += 1;
            if theirs > own {
                violations.push(format!("{} imports crate::{module}", relative.display()));
            }
        }
    }
    assert!(checked > 200, "only {checked} imports checked");
    assert!(
        violations.is_empty(),
        "imports from a layer above:\n{}",
        violations.join("\n")
    );
}

#[test]
fn the_import_scan_sees_code_and_skips_comments() {
    let source =
        "use crate::env::Env;\n// see crate::cli\nlet x = crate::learn::fit(); // crate::sweep\n";
    assert_eq!(imported_modules(source), ["env", "learn"]);
}

/// Every committed text file under `results/` and `models/` (results, profiles, figures as
/// SVG, models) names files relative to the project: no absolute path of a machine.
#[test]
fn no_committed_result_or_model_holds_an_absolute_path() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let listed = std::process::Command::new("git")
        .args(["ls-files", "results", "models"])
        .current_dir(root)
        .output()
        .unwrap();
    assert!(listed.status.success(), "git ls-files failed");
    let files: Vec<PathBuf> = String::from_utf8(listed.stdout)
        .unwrap()
        .lines()
        .map(|line| root.join(line))
        .collect();
    assert!(
        files.len() > 20,
        "only {} committed files found",
        files.len()
    );
    let mut texts = 0;
    for file in files {
        // JSON lines name files in strings: none may start at the root.
        let json = file.extension().is_some_and(|e| e == "jsonl");
        let Ok(text) = fs::read_to_string(&file) else {
            continue; // PNGs and policy files: binary
        };
        texts += 1;
        let here = root.display().to_string();
        for absolute in [
            here.as_str(),
            "/home/",
            "/root/",
            "/tmp/",
            "/work/",
            "/Users/",
        ] {
            assert!(
                !text.contains(absolute),
                "{} holds {absolute:?}",
                file.display()
            );
        }
        assert!(
            !(json && text.contains("\"/")),
            "{} holds a path from the root",
            file.display()
        );
    }
    assert!(texts > 10, "only {texts} text files checked");
}
