//! The build's provenance: the commit and dirty flag of the tree a binary was built
//! from, baked in by this crate's build script (`git describe --always --dirty
//! --abbrev=12` when the crate is compiled), so that a binary reports the tree it
//! was built from whatever that tree holds now, wherever the binary is copied, and
//! never runs git. The script reruns when HEAD, the branch, the index or any tracked
//! file changes, so a commit or an edit rebuilds what links this crate; built
//! without git or outside a git tree (a source archive), the commit is `unknown`.
//!
//! `teleop` (its `--version` and every summary.json's `provenance.commit`) and
//! `teleop-certify` (its `--version`) link it.

include!(concat!(env!("OUT_DIR"), "/build_info.rs"));

#[cfg(test)]
mod tests {
    /// The three constants tell one story: `-dirty` exactly when dirty, `unknown`
    /// exactly when the dirty flag is unknown, and the version line names both.
    #[test]
    fn commit_dirty_flag_and_version_agree() {
        match super::DIRTY {
            None => {
                assert_eq!(super::COMMIT, "unknown");
                assert!(
                    super::VERSION.contains("commit unknown"),
                    "{}",
                    super::VERSION
                );
            }
            Some(dirty) => {
                assert_eq!(super::COMMIT.ends_with("-dirty"), dirty);
                let id = super::COMMIT.trim_end_matches("-dirty");
                assert!(!id.is_empty() && id != "unknown");
                assert!(
                    super::VERSION.contains(&format!("commit {id},")),
                    "{}",
                    super::VERSION
                );
                let says = if dirty { "dirty tree" } else { "clean tree" };
                assert!(super::VERSION.contains(says), "{}", super::VERSION);
            }
        }
        assert!(super::VERSION.starts_with(env!("CARGO_PKG_VERSION")));
    }
}
