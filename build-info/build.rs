//! Bakes the commit of the tree being built into `$OUT_DIR/build_info.rs`: `git
//! describe --always --dirty --abbrev=12` of the workspace, or `unknown` without git
//! or a git tree (a source archive), and reruns whenever that answer can change.

// Cargo reads a build script's instructions from its stdout: a write that fails
// must fail the build, which is what `println!`'s panic does.
#![allow(clippy::disallowed_macros)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// `git -C root ARGS`'s trimmed stdout, `None` when git is missing, fails, or says
/// nothing.
fn git(root: &Path, args: &[&str]) -> Option<String> {
    let out = Command::new("git")
        .arg("-C")
        .arg(root)
        .args(args)
        // `describe --dirty` refreshes the index's stat data and may write it back;
        // that write would make this script's own watch on the index fire again.
        .env("GIT_OPTIONAL_LOCKS", "0")
        .output()
        .ok()?;
    if !out.status.success() {
        return None;
    }
    let text = String::from_utf8(out.stdout).ok()?;
    let text = text.trim_end_matches(['\n', '\r']);
    (!text.is_empty()).then(|| text.to_string())
}

/// Tells cargo to rerun this script when `path` changes; nothing for a path that
/// does not exist (cargo would rerun on every build).
fn watch(path: &Path) {
    if path.exists() {
        println!("cargo:rerun-if-changed={}", path.display());
    }
}

/// Everything whose change can change `git describe --dirty`: HEAD (a checkout), the
/// branch's ref (a commit), packed-refs, the index (staging, a commit), and every
/// tracked file (an edit makes the tree dirty, its revert clean again).
fn watch_tree(root: &Path) {
    let git_path = |p: &str| git(root, &["rev-parse", "--git-path", p]).map(|g| root.join(g));
    for p in ["HEAD", "index", "packed-refs"] {
        if let Some(path) = git_path(p) {
            watch(&path);
        }
    }
    if let Some(branch) = git(root, &["symbolic-ref", "-q", "HEAD"])
        && let Some(path) = git_path(&branch)
    {
        watch(&path);
    }
    if let Some(files) = git(root, &["ls-files", "-z"]) {
        for f in files.split('\0').filter(|f| !f.is_empty()) {
            watch(&root.join(f));
        }
    }
}

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    let manifest = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").unwrap_or_default());
    let root = manifest
        .parent()
        .map_or(manifest.clone(), Path::to_path_buf);
    // Only a tree whose top is this workspace: a copy of the crate inside some other
    // repository must not take that repository's commit.
    let top = git(&root, &["rev-parse", "--show-toplevel"]).map(PathBuf::from);
    let same = |t: &PathBuf| match (t.canonicalize(), root.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    let described = match top.filter(same) {
        Some(_) => {
            watch_tree(&root);
            git(&root, &["describe", "--always", "--dirty", "--abbrev=12"])
        }
        None => None,
    };
    let (commit, dirty) = match &described {
        Some(d) => (d.as_str(), Some(d.ends_with("-dirty"))),
        None => ("unknown", None),
    };
    let version = std::env::var("CARGO_PKG_VERSION").unwrap_or_default();
    let version = match dirty {
        Some(false) => format!("{version} (commit {commit}, clean tree)"),
        Some(true) => format!(
            "{version} (commit {}, dirty tree: built with uncommitted changes)",
            commit.trim_end_matches("-dirty")
        ),
        None => format!("{version} (commit unknown: not built from a git tree)"),
    };
    let out = PathBuf::from(std::env::var_os("OUT_DIR").unwrap_or_default());
    let code = format!(
        "/// `git describe --always --dirty --abbrev=12` of the tree built, or `unknown`.\n\
         pub const COMMIT: &str = {commit:?};\n\
         /// Whether the tree had uncommitted changes; `None`: unknown (no git tree).\n\
         pub const DIRTY: Option<bool> = {dirty:?};\n\
         /// The `--version` text after the program's name: version, commit, dirty flag.\n\
         pub const VERSION: &str = {version:?};\n"
    );
    let path = out.join("build_info.rs");
    if let Err(e) = std::fs::write(&path, code) {
        panic!("cannot write {}: {e}", path.display());
    }
}
