//! Helpers shared by the integration tests (loaded with `mod common;`).
#![allow(dead_code)]

use visync_core::{Model, Simulation};

pub fn models_dir() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models")
}

pub fn load(name: &str) -> Model {
    let path = models_dir().join(name);
    let text = std::fs::read_to_string(&path).unwrap();
    Model::from_toml(&text, &path.display().to_string()).unwrap()
}

pub fn run(model: Model) -> Simulation {
    let mut sim = Simulation::new(model).unwrap();
    sim.run().unwrap();
    sim
}
