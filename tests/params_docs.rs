//! The README's parameter table and config/flow_docking.yaml are generated from the one table
//! in src/params.rs; these tests fail when either drifts (regenerate with
//! `flow_docking params --markdown` / `flow_docking params`).

use flow_docking::params::Params;

fn between<'a>(text: &'a str, begin: &str, end: &str) -> Option<&'a str> {
    let a = text.find(begin)? + begin.len();
    let b = text[a..].find(end)? + a;
    Some(text[a..b].trim())
}

#[test]
fn readme_parameter_table_matches_params_rs() {
    let readme =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/README.md")).unwrap();
    let table = between(&readme, "<!-- params:begin -->", "<!-- params:end -->")
        .expect("README has the params markers");
    assert_eq!(
        table,
        Params::default().markdown_table().trim(),
        "README parameter table drifted: run `flow_docking params --markdown`"
    );
}

#[test]
fn config_yaml_matches_params_rs_and_loads() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/config/flow_docking.yaml");
    let yaml = std::fs::read_to_string(path).unwrap();
    assert_eq!(
        yaml,
        Params::default().to_yaml(),
        "config/flow_docking.yaml drifted: run `flow_docking params > config/flow_docking.yaml`"
    );
    let mut p = Params {
        gain: 99.0,
        ..Params::default()
    };
    p.apply_yaml(&yaml, "flow_docking", "/").unwrap();
    assert_eq!(p, Params::default());
    // Every parameter is documented with a unit or a choice list or is a flag.
    for s in Params::specs() {
        assert!(!s.doc.trim().is_empty(), "{} undocumented", s.name);
    }
}
