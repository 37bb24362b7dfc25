//! The layering that `src/lib.rs` states: its module table lists the
//! modules from the bottom of the data flow up, and a module may import
//! only modules listed above it. This test reads the table and every
//! `crate::` path in `src/` (comments aside) and fails on an import that
//! points down the table, or on a module the table does not list.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The modules in the table's order; modules in one row share a rank.
fn table_order(lib_rs: &str) -> BTreeMap<String, usize> {
    let mut rank = BTreeMap::new();
    let rows = lib_rs
        .lines()
        .filter_map(|l| l.strip_prefix("//! | "))
        .filter(|l| l.starts_with("[`"));
    for (row, line) in rows.enumerate() {
        let first_cell = line.split(" | ").next().unwrap_or("");
        for name in first_cell.split("[`").skip(1) {
            let name = name.split('`').next().unwrap_or("");
            rank.insert(name.to_string(), row);
        }
    }
    rank
}

/// Top-level modules that `text` names through `crate::` paths, with
/// `use crate::{a, b::c}` groups expanded and `//` comments skipped.
fn crate_paths(text: &str) -> BTreeSet<String> {
    let mut found = BTreeSet::new();
    let code: String = text
        .lines()
        .map(|l| match l.find("//") {
            Some(i) => &l[..i],
            None => l,
        })
        .collect::<Vec<_>>()
        .join("\n");
    let mut rest = code.as_str();
    while let Some(i) = rest.find("crate::") {
        rest = &rest[i + "crate::".len()..];
        if let Some(group) = rest.strip_prefix('{') {
            // Top-level names of the group: the identifiers at depth 0.
            let mut depth = 0;
            let mut name = String::new();
            let mut at_start = true;
            for ch in group.chars() {
                match ch {
                    '{' => depth += 1,
                    '}' if depth == 0 => break,
                    '}' => depth -= 1,
                    ',' if depth == 0 => {
                        if !name.is_empty() {
                            found.insert(std::mem::take(&mut name));
                        }
                        at_start = true;
                    }
                    c if depth == 0 && at_start && (c.is_alphanumeric() || c == '_') => name.push(c),
                    _ => {
                        if !name.is_empty() {
                            found.insert(std::mem::take(&mut name));
                            at_start = false;
                        }
                    }
                }
            }
            if !name.is_empty() {
                found.insert(name);
            }
        } else {
            let name: String = rest.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
            if !name.is_empty() {
                found.insert(name);
            }
        }
    }
    found
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// Every import that points down the table: (file, importing module, imported module).
fn violations(src: &Path, rank: &BTreeMap<String, usize>) -> Vec<String> {
    let mut files = Vec::new();
    rust_files(src, &mut files);
    files.sort();
    let mut bad = Vec::new();
    for file in files {
        let rel = file.strip_prefix(src).unwrap();
        let top = rel.components().next().unwrap().as_os_str().to_string_lossy();
        let top = top.trim_end_matches(".rs").to_string();
        // The binary (main.rs and its cli/) sits above the whole library.
        if top == "lib" || top == "main" || top == "cli" {
            continue;
        }
        let Some(&own) = rank.get(&top) else {
            bad.push(format!(
                "{}: module `{top}` is not in the table of src/lib.rs",
                rel.display()
            ));
            continue;
        };
        let text = std::fs::read_to_string(&file).unwrap();
        for used in crate_paths(&text) {
            if let Some(&theirs) = rank.get(&used)
                && theirs > own
            {
                bad.push(format!(
                    "{}: `{top}` imports `{used}`, which src/lib.rs lists below it",
                    rel.display()
                ));
            }
        }
    }
    bad
}

#[test]
fn every_module_imports_only_modules_above_it_in_lib_rs() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let lib_rs = std::fs::read_to_string(root.join("src/lib.rs")).unwrap();
    let rank = table_order(&lib_rs);
    // The table names every module that lib.rs declares.
    for line in lib_rs.lines() {
        if let Some(name) = line.strip_prefix("pub mod ").and_then(|l| l.strip_suffix(';')) {
            assert!(
                rank.contains_key(name),
                "src/lib.rs declares `{name}` but its table does not list it"
            );
        }
    }
    assert!(rank.len() >= 15, "the table of src/lib.rs was not found: {rank:?}");
    let bad = violations(&root.join("src"), &rank);
    assert!(bad.is_empty(), "layering broken:\n{}", bad.join("\n"));
}

/// The submodule order that `src/segnet/mod.rs` states ("ops -> loss /
/// optim -> model -> ..."), as ranks.
fn segnet_order(mod_rs: &str) -> BTreeMap<String, usize> {
    let text: String = mod_rs
        .lines()
        .filter_map(|l| l.strip_prefix("//!"))
        .collect::<Vec<_>>()
        .join(" ");
    let start = text
        .find("the stack is one way")
        .expect("segnet/mod.rs states its stack");
    let stack = &text[start..];
    let stack = &stack[stack.find(':').unwrap() + 1..];
    let stack = &stack[..stack.find('.').unwrap()];
    let mut rank = BTreeMap::new();
    for (i, group) in stack.split("->").enumerate() {
        for name in group.split('/') {
            rank.insert(name.trim().to_string(), i);
        }
    }
    rank
}

/// Inside `segnet` the same rule holds for its submodules.
#[test]
fn segnet_submodules_import_only_those_before_them() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("src/segnet");
    let rank = segnet_order(&std::fs::read_to_string(root.join("mod.rs")).unwrap());
    assert!(rank.len() >= 12, "{rank:?}");
    let mut files = Vec::new();
    rust_files(&root, &mut files);
    let mut bad = Vec::new();
    for file in files {
        let rel = file.strip_prefix(&root).unwrap();
        let own = rel.components().next().unwrap().as_os_str().to_string_lossy();
        let own = own.trim_end_matches(".rs").to_string();
        if own == "mod" {
            continue;
        }
        let Some(&own_rank) = rank.get(&own) else {
            bad.push(format!(
                "segnet/{}: `{own}` is not in segnet/mod.rs's stack",
                rel.display()
            ));
            continue;
        };
        let text = std::fs::read_to_string(&file).unwrap();
        // `super::` names a sibling only in segnet's own files, not in
        // those of a folder module (model/, train/).
        let top_level = rel.components().count() == 1;
        let mut used: BTreeSet<String> = crate_paths(&text.replace("crate::segnet::", "crate::"));
        if top_level {
            used.extend(crate_paths(&text.replace("super::", "crate::")));
        }
        for name in used {
            if let Some(&theirs) = rank.get(&name)
                && theirs > own_rank
            {
                bad.push(format!(
                    "segnet/{}: `{own}` imports `{name}`, which comes after it",
                    rel.display()
                ));
            }
        }
    }
    assert!(bad.is_empty(), "segnet layering broken:\n{}", bad.join("\n"));
}

#[test]
fn the_checker_sees_single_grouped_and_nested_imports_and_skips_comments() {
    let text = "use crate::alpha::X;\nuse crate::{beta, gamma::{A, B}, delta::C};\nlet y = crate::epsilon::f();\n// crate::zeta in a comment\nfn g() {} // crate::eta\n";
    let found: Vec<_> = crate_paths(text).into_iter().collect();
    assert_eq!(found, ["alpha", "beta", "delta", "epsilon", "gamma"]);

    // A module that imports one below it is reported; one above is not.
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("low.rs"), "use crate::high::Thing;\n").unwrap();
    std::fs::write(dir.path().join("high.rs"), "use crate::low::Other;\n").unwrap();
    let rank = table_order("//! | [`low`] | bottom |\n//! | [`high`] | top |\n");
    let bad = violations(dir.path(), &rank);
    assert_eq!(bad.len(), 1, "{bad:?}");
    assert!(bad[0].contains("`low` imports `high`"), "{bad:?}");

    // The segnet stack is read from its prose, groups split by `/`.
    let order = segnet_order("//! Inside (see x.rs), the stack is one way: a -> b /\n//! c -> d. More.\n");
    let expected: BTreeMap<String, usize> = [("a", 0), ("b", 1), ("c", 1), ("d", 2)]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
    assert_eq!(order, expected);
}
