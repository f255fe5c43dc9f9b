//! Every repository path that the README and the docs name exists (paths into generated
//! folders, the system or the user's home are not the repository's and are skipped).

use std::path::Path;

const DOCS: &[&str] = &["README.md", "docs", "models", "bench", "envs/README.md", "fmu/README.md", "bindings/python/README.md", "crates/tabpfn/README.md"];
/// Generated or outside the repository.
const SKIP: &[&str] = &["runs/", "build/", "target/", "/", "~", "$", ".venv", "RUN/", "PREFIX", "<", "http", "fuzz/corpus", "fuzz/artifacts"];

fn markdown_files(root: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for d in DOCS {
        let p = root.join(d);
        if p.is_dir() {
            let mut stack = vec![p];
            while let Some(dir) = stack.pop() {
                for e in std::fs::read_dir(&dir).unwrap() {
                    let e = e.unwrap().path();
                    if e.is_dir() {
                        stack.push(e);
                    } else if e.extension().is_some_and(|x| x == "md") {
                        out.push(e);
                    }
                }
            }
        } else {
            out.push(p);
        }
    }
    out
}

/// Backticked tokens that look like repository paths: a slash, no spaces, and a folder or
/// file of the repository (or of the document's own folder) as first component.
fn candidate_paths(text: &str, roots: &[&Path]) -> Vec<String> {
    let mut out = Vec::new();
    for (i, chunk) in text.split('`').enumerate() {
        if i % 2 == 0 || chunk.contains(char::is_whitespace) || !chunk.contains('/') {
            continue;
        }
        if SKIP.iter().any(|s| chunk.starts_with(s)) || chunk.contains('*') || chunk.contains('{') {
            continue;
        }
        let first = chunk.split('/').next().unwrap();
        let path = chunk.split(':').next().unwrap().trim_end_matches(&[')', ',', '.'][..]);
        if roots.iter().any(|r| r.join(first).exists()) {
            out.push(path.to_string());
        }
    }
    out
}

#[test]
fn every_path_in_the_docs_exists() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut missing = Vec::new();
    let mut checked = 0;
    for f in markdown_files(root) {
        let text = std::fs::read_to_string(&f).unwrap();
        let here = f.parent().unwrap();
        for p in candidate_paths(&text, &[root, here]) {
            checked += 1;
            if !root.join(&p).exists() && !here.join(&p).exists() {
                missing.push(format!("{}: `{p}`", f.strip_prefix(root).unwrap().display()));
            }
        }
        assert!(!text.contains("../shared") && !text.contains("/work/"), "{} points outside the repository", f.display());
    }
    assert!(checked > 30, "only {checked} paths found: the scanner is broken");
    assert!(missing.is_empty(), "paths named in the docs that do not exist:\n{}", missing.join("\n"));
}
