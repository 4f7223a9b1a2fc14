//! End to end: PPO balances the project simulator's cart-pole for whole 500-step episodes.

#[test]
fn ppo_balances_the_cartpole_for_whole_episodes() {
    let out = std::env::temp_dir().join(format!("ceer-cartpole-test-{}", std::process::id()));
    let result = std::process::Command::new(env!("CARGO_BIN_EXE_ceer"))
        .args([
            "train",
            "cartpole",
            // 1M steps: with the fused engine 11 of 12 seeds (0–11) balance after 500k, this
            // one (7) after 700k; the margin keeps the test about the trainer, not the seed.
            "--steps",
            "1000000",
            "--seed",
            "7",
            "--json",
            "--threads",
            "1",
            "--out",
        ])
        .arg(&out)
        .output()
        .expect("ceer runs");
    assert!(
        result.status.success(),
        "{}",
        String::from_utf8_lossy(&result.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&result.stdout).expect("one JSON object");
    let balanced = v["episodes_balanced_full_length"].as_u64().unwrap();
    assert!(
        balanced >= 9,
        "only {balanced}/10 evaluation episodes lasted 500 steps: {v}"
    );
    let _ = std::fs::remove_dir_all(out);
}
