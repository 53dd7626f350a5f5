//! Study files: the shipped ones load; bad ones are refused with the key named.

use std::path::{Path, PathBuf};

use tuner::space::Distribution;
use tuner::study::Study;

fn repo() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
}

/// A study text in config/studies/ (so `base` resolves as in the shipped files).
fn parse(text: &str) -> Result<Study, String> {
    Study::from_toml_str(text, "test.toml", &repo().join("config/studies"), "test")
        .map_err(|e| e.to_string())
}

const HEAD: &str = "base = \"../trials/plus-optuna-20260409-t00.toml\"\n";

#[test]
fn shipped_studies_load_with_their_spaces() {
    let a = Study::load(&repo().join("config/studies/stage-a.toml")).unwrap();
    assert_eq!(a.name, "stage-a");
    let names: Vec<&str> = a.space.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "alpha",
            "gamma_adapt",
            "gamma_link",
            "k_delta",
            "max_control",
            "sigma_mod",
            "zeta_leak",
            "zeta_soft"
        ]
    );
    assert!(a.space.iter().all(|p| p.inferred && p.key.0 == "npid"));
    assert_eq!(a.protocol.duration, 60.0);
    for f in ["stage-a-pid.toml", "stage-a-pid_ff.toml"] {
        let s = Study::load(&repo().join("config/studies").join(f)).unwrap();
        assert!(s.space.iter().any(|p| p.key == ("pid".into(), "kp".into())), "{f}");
        assert_eq!(s.protocol.duration, 60.0);
    }
}

#[test]
fn trial_config_sets_exactly_the_tuned_keys() {
    let a = Study::load(&repo().join("config/studies/stage-a.toml")).unwrap();
    let x: Vec<f64> = a
        .space
        .iter()
        .map(|p| match p.dist {
            Distribution::Float { high, .. } => high,
            _ => unreachable!(),
        })
        .collect();
    let cfg = a.config_for(&x).unwrap();
    assert_eq!(cfg.npid.alpha, 11.825151877782815);
    assert_eq!(cfg.npid.zeta_soft, 1.2659841460955368);
    // Fixed values stay the archive's.
    assert_eq!(cfg.npid.zeta0, a.base.npid.zeta0);
    assert_eq!(cfg.tracking, a.base.tracking);
}

#[test]
fn unknown_keys_are_refused() {
    let e = parse(&format!(
        "{HEAD}bogus = 1\n[space.alpha]\ntype = \"float\"\nlow = 7.0\nhigh = 8.0\n"
    ))
    .unwrap_err();
    assert!(e.contains("bogus"), "{e}");
    let e = parse(&format!(
        "{HEAD}[space.alpha]\ntype = \"float\"\nlow = 7.0\nhigh = 8.0\nlgo = true\n"
    ))
    .unwrap_err();
    assert!(e.contains("lgo"), "{e}");
}

#[test]
fn bad_bounds_name_the_key() {
    let e = parse(&format!("{HEAD}[space.alpha]\ntype = \"float\"\nlow = 9.0\nhigh = 8.0\n"))
        .unwrap_err();
    assert!(e.contains("alpha") && e.contains("low = 9 > high = 8"), "{e}");
    let e = parse(&format!(
        "{HEAD}[space.zeta_leak]\ntype = \"float\"\nlow = 0.0\nhigh = 0.1\nlog = true\n"
    ))
    .unwrap_err();
    assert!(e.contains("zeta_leak") && e.contains("log"), "{e}");
    let e =
        parse(&format!("{HEAD}[space.rbf_nodes]\ntype = \"int\"\nlow = 3\nhigh = 12\nstep = 2\n"))
            .unwrap_err();
    assert!(e.contains("rbf_nodes") && e.contains("multiple"), "{e}");
}

#[test]
fn empty_space_and_unplaceable_names_are_refused() {
    let e = parse(HEAD).unwrap_err();
    assert!(e.contains("space") && e.contains("empty"), "{e}");
    let e = parse(&format!("{HEAD}[space.nonsense]\ntype = \"float\"\nlow = 0.0\nhigh = 1.0\n"))
        .unwrap_err();
    assert!(e.contains("nonsense") && e.contains("SECTION.KEY"), "{e}");
    // A value the controller config refuses (gamma_link must be > 0) is caught at load time.
    let e = parse(&format!("{HEAD}[space.gamma_link]\ntype = \"float\"\nlow = -1.0\nhigh = 1.0\n"))
        .unwrap_err();
    assert!(e.contains("gamma_link"), "{e}");
}

#[test]
fn int_and_categorical_parameters_reach_the_config() {
    let s = parse(&format!(
        "{HEAD}[space.rbf_nodes]\ntype = \"int\"\nlow = 3\nhigh = 11\nstep = 2\n\
         [space.phi_form]\ntype = \"categorical\"\nchoices = [\"deployed_vector\", \"paper_a\"]\n"
    ))
    .unwrap();
    let order: Vec<&str> = s.space.iter().map(|p| p.name.as_str()).collect();
    let mut x = vec![0.0; 2];
    x[order.iter().position(|n| *n == "rbf_nodes").unwrap()] = 7.0;
    x[order.iter().position(|n| *n == "phi_form").unwrap()] = 1.0;
    let cfg = s.config_for(&x).unwrap();
    assert_eq!(cfg.npid.rbf_nodes, 7);
    assert_eq!(cfg.npid.phi_form, npid::config::PhiFormName::PaperA);
    let _ = Path::new(".");
}
