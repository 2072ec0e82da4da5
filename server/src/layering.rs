//! The layering of ARCHITECTURE.md, checked on the source: which module folders may name
//! which, and no circle of imports among the files of one folder. Cargo enforces the crates'
//! own boundaries (control, runtime and ethercat cannot reach this crate); this test enforces
//! the ones inside it.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

fn source_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("src")
}

/// Every `.rs` file below `dir`.
fn files_below(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).unwrap_or_else(|e| panic!("{}: {e}", d.display())) {
            let path = entry.expect("a directory entry").path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e == "rs") {
                out.push(path);
            }
        }
    }
    out.sort();
    out
}

/// A file's code without its comments and without its unit tests (which may use anything).
fn code_of(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let text = match text.find("#[cfg(test)]\nmod tests") {
        Some(at) => &text[..at],
        None => &text[..],
    };
    text.lines()
        .map(|l| match l.find("//") {
            Some(at) => &l[..at],
            None => l,
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// Paths `crate::a::b…` named in `code` (every use, also inline ones), as `a::b`.
fn crate_paths(code: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = code;
    while let Some(at) = rest.find("crate::") {
        let tail = &rest[at + "crate::".len()..];
        let path: String = tail
            .chars()
            .take_while(|c| c.is_alphanumeric() || *c == '_' || *c == ':')
            .collect();
        out.push(path.trim_end_matches(':').to_string());
        rest = tail;
    }
    out
}

/// `folder`'s files that name any of `forbidden` (each a `crate::` path prefix).
fn offenders(folder: &str, forbidden: &[&str]) -> Vec<String> {
    let mut found = Vec::new();
    for file in files_below(&source_root().join(folder)) {
        for path in crate_paths(&code_of(&file)) {
            if forbidden
                .iter()
                .any(|f| path == *f || path.starts_with(&format!("{f}::")))
            {
                found.push(format!("{} names crate::{path}", file.display()));
            }
        }
    }
    found
}

#[test]
fn api_and_fleet_never_import_each_other() {
    let mut found = offenders("api", &["fleet"]);
    found.extend(offenders("fleet", &["api"]));
    assert!(found.is_empty(), "{found:#?}");
}

#[test]
fn the_station_and_the_http_pieces_never_import_the_api_or_the_fleet_page() {
    let mut found = offenders("station", &["api", "fleet::page", "commands", "cli"]);
    found.extend(offenders("http", &["api", "fleet", "station", "commands"]));
    assert!(found.is_empty(), "{found:#?}");
}

#[test]
fn the_lower_crates_never_depend_on_the_server() {
    let workspace = Path::new(env!("CARGO_MANIFEST_DIR"));
    for manifest in [
        workspace.join("../control/Cargo.toml"),
        workspace.join("runtime/Cargo.toml"),
        workspace.join("ethercat/Cargo.toml"),
    ] {
        let text = std::fs::read_to_string(&manifest)
            .unwrap_or_else(|e| panic!("{}: {e}", manifest.display()));
        let table: toml::Table = text.parse().expect("a Cargo manifest");
        for section in ["dependencies", "dev-dependencies"] {
            let Some(deps) = table.get(section).and_then(|d| d.as_table()) else {
                continue;
            };
            for forbidden in ["trident", "axum", "hyper", "tokio", "zenoh"] {
                assert!(
                    !deps.contains_key(forbidden),
                    "{} [{section}] names {forbidden}",
                    manifest.display()
                );
            }
        }
    }
}

/// The sibling modules each file of `folder` names (`super::x` or `crate::<folder>::x`),
/// leaving out the folder's own `mod.rs` (which declares and re-exports them all).
fn sibling_graph(folder: &Path, module_path: &str) -> BTreeMap<String, BTreeSet<String>> {
    let mut siblings = BTreeSet::new();
    let mut files = Vec::new();
    for entry in std::fs::read_dir(folder)
        .expect("a module folder")
        .flatten()
    {
        let path = entry.path();
        let name = if path.is_dir() {
            path.join("mod.rs")
                .exists()
                .then(|| path.file_name().unwrap().to_string_lossy().to_string())
        } else {
            path.file_stem()
                .filter(|_| path.extension().is_some_and(|e| e == "rs"))
                .map(|s| s.to_string_lossy().to_string())
                .filter(|s| s != "mod")
        };
        if let Some(name) = name {
            siblings.insert(name.clone());
            files.push((name, path));
        }
    }
    let mut graph = BTreeMap::new();
    for (name, path) in files {
        let sources = if path.is_dir() {
            files_below(&path)
        } else {
            vec![path]
        };
        let mut named = BTreeSet::new();
        for source in sources {
            let code = code_of(&source);
            let mut push = |word: &str| {
                let first: String = word
                    .chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_')
                    .collect();
                if siblings.contains(&first) && first != name {
                    named.insert(first);
                }
            };
            // `super::` from a file directly in the folder is the folder itself.
            if source.parent() == Some(folder) {
                for (at, _) in code.match_indices("super::") {
                    push(&code[at + "super::".len()..]);
                }
            }
            let prefix = format!("{module_path}::");
            for path in crate_paths(&code) {
                if let Some(rest) = path.strip_prefix(&prefix) {
                    push(rest);
                }
            }
        }
        graph.insert(name, named);
    }
    graph
}

/// A circle in `graph`, if there is one.
fn circle(graph: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        node: &str,
        graph: &BTreeMap<String, BTreeSet<String>>,
        path: &mut Vec<String>,
        done: &mut BTreeSet<String>,
    ) -> Option<Vec<String>> {
        if let Some(at) = path.iter().position(|n| n == node) {
            let mut found = path[at..].to_vec();
            found.push(node.to_string());
            return Some(found);
        }
        if done.contains(node) {
            return None;
        }
        path.push(node.to_string());
        for next in graph.get(node).into_iter().flatten() {
            if let Some(found) = visit(next, graph, path, done) {
                return Some(found);
            }
        }
        path.pop();
        done.insert(node.to_string());
        None
    }
    let mut done = BTreeSet::new();
    graph
        .keys()
        .find_map(|n| visit(n, graph, &mut Vec::new(), &mut done))
}

#[test]
fn no_module_folder_has_an_import_circle() {
    let root = source_root();
    let mut folders = vec![];
    for file in files_below(&root) {
        if file.file_name().is_some_and(|f| f == "mod.rs") {
            folders.push(file.parent().unwrap().to_path_buf());
        }
    }
    for folder in folders {
        let module_path = folder
            .strip_prefix(&root)
            .unwrap()
            .to_string_lossy()
            .replace('/', "::");
        let graph = sibling_graph(&folder, &module_path);
        assert_eq!(
            circle(&graph),
            None,
            "a circle of imports in {}",
            folder.display()
        );
    }
}

#[test]
fn the_circle_finder_finds_circles() {
    let graph: BTreeMap<String, BTreeSet<String>> = [
        ("a", vec!["b"]),
        ("b", vec!["c"]),
        ("c", vec!["a"]),
        ("d", vec![]),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v.into_iter().map(String::from).collect()))
    .collect();
    assert_eq!(
        circle(&graph),
        Some(vec!["a".into(), "b".into(), "c".into(), "a".into()])
    );
    let mut acyclic = graph.clone();
    acyclic.get_mut("c").unwrap().clear();
    assert_eq!(circle(&acyclic), None);
    assert_eq!(
        crate_paths("use crate::api::error::ApiError; x = crate::station::Station::start();"),
        vec!["api::error::ApiError", "station::Station::start"]
    );
}
