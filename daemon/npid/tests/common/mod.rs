//! Shared test helpers: paths into ../shared and the repo's config/.
#![allow(dead_code)]

use std::path::PathBuf;

pub fn repo() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
}

pub fn companion(rel: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/companion/")).join(rel)
}

pub fn headline_log() -> npid::replay::Log {
    let text = std::fs::read_to_string(companion("data/best_results/raw/nuss_break_c12a_300.csv"))
        .unwrap();
    npid::replay::Log::parse(&text).unwrap()
}

pub fn config(name: &str) -> npid::config::Config {
    npid::config::Config::load(&repo().join("config").join(name)).unwrap()
}
