//! The real `stagger-learner recoverability` command: the estimate of an expert's `mu` where it is
//! known (xor-feedback: one wrong press costs one step; xor: the whole horizon), as JSON and as
//! text, the same for the same seed; a space with nothing to deviate to is an error.

mod support;

use support::learner;

fn run(args: &[&str]) -> (Option<i32>, String, String) {
    let o = learner()
        .arg("recoverability")
        .args(args)
        .output()
        .expect("the stagger-learner binary starts");
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn the_estimate_matches_the_known_recoverability_and_is_reproducible() {
    let (code, out, err) = run(&["--env", "xor-feedback", "--states", "40", "--json"]);
    assert_eq!(code, Some(0), "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    assert_eq!(v["max"]["value"], 1.0);
    assert_eq!(v["states"], 40);
    assert_eq!(v["gaps"].as_array().unwrap().len(), 40);

    let (code, text, err) = run(&["--env", "xor", "--states", "100", "--seed", "4"]);
    assert_eq!(code, Some(0), "{err}");
    assert!(
        text.contains("mu-hat (largest gap) 10.000"),
        "xor's mu is its horizon: {text}"
    );
    assert_eq!(
        run(&["--env", "xor", "--states", "100", "--seed", "4"]).1,
        text
    );

    let (code, _, err) = run(&["--env", "xor", "--states", "0"]);
    assert_eq!(code, Some(1));
    assert!(
        err.starts_with("error: estimating xor's recoverability"),
        "{err}"
    );
}
