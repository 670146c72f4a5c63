//! The workspace's crate boundaries, read from `cargo metadata` (docs/ARCHITECTURE.md,
//! "Crates"): the members are the ones the architecture names, the executor that runs on the
//! cell PC (`pmc-rt`) pulls in no solver, TUI, plotting or recording crate, directly or through
//! another crate, and the wire formats (`pmc-proto`) are `no_std` with a small closure.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::process::Command;

use serde_json::Value;

/// What the crate on the cell PC's RT core must never link (issue 10): the SOCP solver, the
/// plotting and TUI libraries, the MCAP writer.
const FORBIDDEN_IN_RT: [&str; 4] = ["clarabel", "plotters", "ratatui", "mcap"];

/// The workspace's packages and, per package name, the names of the packages it depends on for
/// building and running (normal and build dependencies; dev-dependencies are left out: they
/// are not part of what a dependent links).
struct Graph {
    members: BTreeSet<String>,
    deps: BTreeMap<String, BTreeSet<String>>,
}

impl Graph {
    /// Reads `cargo metadata`'s JSON: `packages` for the ids' names, `resolve.nodes` for the
    /// edges with their kinds.
    fn from_metadata(meta: &Value) -> Graph {
        let name_of: BTreeMap<&str, &str> = meta["packages"]
            .as_array()
            .expect("packages")
            .iter()
            .map(|p| (p["id"].as_str().unwrap(), p["name"].as_str().unwrap()))
            .collect();
        let members = meta["workspace_members"]
            .as_array()
            .expect("workspace_members")
            .iter()
            .map(|id| name_of[id.as_str().unwrap()].to_string())
            .collect();
        let mut deps = BTreeMap::new();
        for node in meta["resolve"]["nodes"].as_array().expect("resolve.nodes") {
            let from = name_of[node["id"].as_str().unwrap()].to_string();
            let to: BTreeSet<String> = node["deps"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|d| {
                    d["dep_kinds"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .any(|k| k["kind"].is_null() || k["kind"] == "build")
                })
                .map(|d| name_of[d["pkg"].as_str().unwrap()].to_string())
                .collect();
            deps.entry(from).or_insert_with(BTreeSet::new).extend(to);
        }
        Graph { members, deps }
    }

    /// Every package `root` depends on, directly or through others, with one path to each
    /// (`root -> a -> b`), so a failure names how a forbidden crate came in.
    fn closure(&self, root: &str) -> BTreeMap<String, String> {
        let mut seen = BTreeMap::new();
        let mut stack = vec![(root.to_string(), root.to_string())];
        while let Some((name, path)) = stack.pop() {
            for d in self.deps.get(&name).into_iter().flatten() {
                if !seen.contains_key(d) {
                    let p = format!("{path} -> {d}");
                    seen.insert(d.clone(), p.clone());
                    stack.push((d.clone(), p));
                }
            }
        }
        seen
    }

    /// The forbidden packages in `root`'s closure, each with its path.
    fn forbidden_in(&self, root: &str, forbidden: &[&str]) -> Vec<String> {
        let closure = self.closure(root);
        forbidden
            .iter()
            .filter_map(|f| closure.get(*f).cloned())
            .collect()
    }
}

fn metadata() -> Value {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = Command::new(env!("CARGO"))
        .args(["metadata", "--format-version", "1", "--manifest-path"])
        .arg(root.join("Cargo.toml"))
        .output()
        .expect("cargo metadata runs");
    assert!(
        out.status.success(),
        "cargo metadata failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("cargo metadata prints JSON")
}

#[test]
fn the_workspace_has_one_crate_per_boundary() {
    let g = Graph::from_metadata(&metadata());
    let expected = [
        "pmc",
        // The criterion benchmarks (benches/), bench targets only.
        "pmc-benches",
        "pmc-config",
        "pmc-dynamics",
        "pmc-model",
        "pmc-proto",
        "pmc-rt",
        "pmc-sim",
        "pmc-table",
    ];
    assert_eq!(
        g.members,
        expected
            .iter()
            .map(|s| s.to_string())
            .collect::<BTreeSet<_>>()
    );
}

#[test]
fn the_executor_crate_links_no_solver_tui_plotting_or_recorder() {
    let g = Graph::from_metadata(&metadata());
    let found = g.forbidden_in("pmc-rt", &FORBIDDEN_IN_RT);
    assert!(found.is_empty(), "pmc-rt depends on {found:#?}");
    // The drive simulator runs beside the executor on a test bench: the same rule.
    let found = g.forbidden_in("pmc-sim", &FORBIDDEN_IN_RT);
    assert!(found.is_empty(), "pmc-sim depends on {found:#?}");
    // drive-sim's twin moves the robot by the model (pmc-dynamics), never by the planner: what
    // the planner gets wrong must not be shared by the plant that is to show it.
    let found = g.forbidden_in("pmc-sim", &["pmc-model"]);
    assert!(found.is_empty(), "pmc-sim depends on {found:#?}");
    assert!(g.forbidden_in("pmc-dynamics", &FORBIDDEN_IN_RT).is_empty());
    // And the check sees a dependency when there is one: the planner does use clarabel.
    assert_eq!(
        g.forbidden_in("pmc-model", &FORBIDDEN_IN_RT),
        vec!["pmc-model -> clarabel".to_string()]
    );
}

#[test]
fn the_closure_follows_transitive_dependencies_and_skips_dev_ones() {
    // A made-up graph in cargo metadata's shape: rt -> cfg -> solver (normal), rt -> bench
    // (dev only), so the solver is found through cfg and the dev dependency is not.
    let pkg = |n: &str| serde_json::json!({"id": format!("id-{n}"), "name": n});
    let dep = |n: &str, kind: Value| serde_json::json!({"pkg": format!("id-{n}"), "dep_kinds": [{"kind": kind}]});
    let meta = serde_json::json!({
        "packages": [pkg("rt"), pkg("cfg"), pkg("solver"), pkg("bench")],
        "workspace_members": ["id-rt"],
        "resolve": {"nodes": [
            {"id": "id-rt", "deps": [dep("cfg", Value::Null), dep("bench", "dev".into())]},
            {"id": "id-cfg", "deps": [dep("solver", Value::Null)]},
            {"id": "id-solver", "deps": []},
            {"id": "id-bench", "deps": [dep("solver", "build".into())]},
        ]},
    });
    let g = Graph::from_metadata(&meta);
    assert_eq!(
        g.forbidden_in("rt", &["solver", "bench"]),
        vec!["rt -> cfg -> solver".to_string()]
    );
}

#[test]
fn the_wire_formats_are_no_std_and_depend_on_little() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let lib = std::fs::read_to_string(root.join("crates/pmc-proto/src/lib.rs")).unwrap();
    assert!(
        lib.lines().any(|l| l.trim() == "#![no_std]"),
        "crates/pmc-proto/src/lib.rs lacks #![no_std]"
    );
    // A std-only crate in the closure would make #![no_std] a claim the build does not keep.
    let g = Graph::from_metadata(&metadata());
    let closure: BTreeSet<String> = g.closure("pmc-proto").into_keys().collect();
    let allowed: BTreeSet<String> = [
        "cfg-if",
        "crc32fast",
        "hash32",
        "heapless",
        "libm",
        "proc-macro2",
        "quote",
        "stable_deref_trait",
        "syn",
        "thiserror",
        "thiserror-impl",
        "unicode-ident",
        "byteorder",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let extra: Vec<_> = closure.difference(&allowed).collect();
    assert!(
        extra.is_empty(),
        "pmc-proto depends on {extra:?}: add them here only if they are no_std"
    );
}
