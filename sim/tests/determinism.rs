//! Bit-for-bit determinism: same seed and actions give the same digest, in one process, in
#![allow(clippy::unwrap_used)] // A panic in a test is a failed test, with its message.
//! separate processes, and after a save and restore; a committed golden digest catches
//! accidental changes to the simulation.
mod common;

use std::process::Command;

use common::*;
use momart_sim::{SimState, exercise_action};

const SEED: u64 = 7;
const STEPS: u32 = 1000;
const GOLDEN: &str = "tests/golden/exercise_seed7_1000_steps.digest";

fn exercise_digest(seed: u64, steps: u32) -> String {
    let mut env = physics_env(seed);
    for i in 0..steps {
        env.step(&exercise_action(i)).unwrap();
    }
    env.digest()
}

fn cli_digest() -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_momart-sim"))
        .args(["digest", "--seed", &SEED.to_string(), "--steps", &STEPS.to_string()])
        .output()
        .expect("the momart-sim binary runs");
    assert!(out.status.success(), "momart-sim digest failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap().trim().to_owned()
}

#[test]
fn same_seed_and_actions_give_the_same_digest_in_one_process_and_in_two() {
    let first = exercise_digest(SEED, STEPS);
    let second = exercise_digest(SEED, STEPS);
    assert_eq!(first, second, "two runs in one process differ");
    let (a, b) = (cli_digest(), cli_digest());
    assert_eq!(a, b, "two separate processes differ");
    assert_eq!(a, first, "a separate process differs from this one");
    assert_ne!(exercise_digest(SEED + 1, 50), exercise_digest(SEED, 50), "another seed gives another episode");
}

/// Regenerate with `MOMART_BLESS=1 cargo test -p momart-sim --test determinism` after an
/// intended change to the simulation, and say why in the commit.
#[test]
fn the_golden_digest_is_unchanged() {
    let digest = exercise_digest(SEED, STEPS);
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(GOLDEN);
    if std::env::var_os("MOMART_BLESS").is_some() {
        std::fs::write(&path, format!("{digest}\n")).unwrap();
    }
    let golden = std::fs::read_to_string(&path).expect("the golden digest is committed");
    assert_eq!(digest, golden.trim(), "the simulation changed (see {GOLDEN} to bless an intended change)");
}

#[test]
fn a_restored_state_continues_identically() {
    let mut original = physics_env(SEED);
    for i in 0..150 {
        original.step(&exercise_action(i)).unwrap();
    }
    let saved = original.save_state().unwrap();
    let bytes = saved.to_bytes().unwrap();
    let at_save = original.digest();
    for i in 150..300 {
        original.step(&exercise_action(i)).unwrap();
    }

    // Restore into an env that is elsewhere: another seed, other steps taken.
    let mut restored = physics_env(99);
    run(&mut restored, &action([0.5, 0.2], [0.0; 3], [0.0; 3], true, false), 20);
    restored.restore(&SimState::from_bytes(&bytes).unwrap()).unwrap();
    assert_eq!(restored.digest(), at_save, "the restored state is the saved one");
    for i in 150..300 {
        restored.step(&exercise_action(i)).unwrap();
    }
    assert_eq!(restored.digest(), original.digest(), "the restored run diverged");
}
