//! The bridge's wire format, both directions, as pure functions (the worker script speaks the other
//! side; its docstring has the same table).
//!
//! Frames are a little-endian `u32` length and that many bytes. A request starts with an opcode byte
//! (`M` make, `R` reset, `S` step, `Q` quit); a reply starts with a status byte, `0` and the payload or
//! `1` and a UTF-8 error message.

use crate::space::{Action, Space};

/// Largest reply accepted (a make reply lists every bound; a step reply is a few hundred bytes).
pub const MAX_FRAME: usize = 1 << 20;

/// A request to the worker, framed.
pub fn make_request(kind: &str, id: &str, kwargs: &serde_json::Value) -> Vec<u8> {
    let body = serde_json::json!({ "kind": kind, "id": id, "kwargs": kwargs }).to_string();
    frame(b'M', body.as_bytes())
}

/// A reset request, framed.
pub fn reset_request(seed: u64) -> Vec<u8> {
    frame(b'R', &seed.to_le_bytes())
}

/// A step request, framed: an `i64` for a discrete action, `f32`s for a continuous one.
pub fn step_request(action: &Action) -> Vec<u8> {
    match action {
        Action::Discrete(i) => frame(b'S', &(*i as i64).to_le_bytes()),
        Action::Continuous(v) => {
            let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
            frame(b'S', &bytes)
        }
    }
}

fn frame(op: u8, body: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(5 + body.len());
    out.extend_from_slice(&(body.len() as u32 + 1).to_le_bytes());
    out.push(op);
    out.extend_from_slice(body);
    out
}

/// A reply's payload, or the worker's error message.
pub fn split_reply(frame: &[u8]) -> Result<Result<&[u8], String>, String> {
    match frame.split_first() {
        Some((0, payload)) => Ok(Ok(payload)),
        Some((1, message)) => Ok(Err(String::from_utf8_lossy(message).into_owned())),
        Some((s, _)) => Err(format!("unknown reply status {s}")),
        None => Err("empty reply".into()),
    }
}

/// The spaces in a make reply (`null` bounds are infinite, as in the worker's JSON).
pub fn parse_spaces(payload: &[u8]) -> Result<(Space, Space, Option<usize>), String> {
    let v: serde_json::Value =
        serde_json::from_slice(payload).map_err(|e| format!("make reply is not JSON: {e}"))?;
    let space = |key: &str| -> Result<Space, String> {
        let s = v.get(key).ok_or(format!("make reply has no {key}"))?;
        if let Some(n) = s.get("discrete") {
            let n = n.as_u64().filter(|&n| n > 0).ok_or("bad discrete size")?;
            return Ok(Space::Discrete { n: n as usize });
        }
        let b = s
            .get("box")
            .ok_or(format!("{key} is neither discrete nor box"))?;
        let bounds = |side: &str, inf: f32| -> Result<Vec<f32>, String> {
            b.get(side)
                .and_then(|x| x.as_array())
                .ok_or(format!("{key} has no {side} bounds"))?
                .iter()
                .map(|x| match x {
                    serde_json::Value::Null => Ok(inf),
                    x => x
                        .as_f64()
                        .map(|f| f as f32)
                        .ok_or(format!("{key} bound {x} is not a number")),
                })
                .collect()
        };
        let (low, high) = (
            bounds("low", f32::NEG_INFINITY)?,
            bounds("high", f32::INFINITY)?,
        );
        if low.len() != high.len() || low.is_empty() {
            return Err(format!(
                "{key} has {} low and {} high bounds",
                low.len(),
                high.len()
            ));
        }
        Ok(Space::Box { low, high })
    };
    let horizon = v
        .get("max_episode_steps")
        .and_then(|h| h.as_u64())
        .map(|h| h as usize);
    Ok((space("observation_space")?, space("action_space")?, horizon))
}

/// An observation of `dim` finite `f32`s.
pub fn parse_obs(payload: &[u8], dim: usize) -> Result<Vec<f32>, String> {
    if payload.len() != dim * 4 {
        return Err(format!(
            "observation of {} bytes, expected {dim} f32 values",
            payload.len()
        ));
    }
    let obs: Vec<f32> = payload
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    if let Some((i, x)) = obs.iter().enumerate().find(|(_, x)| !x.is_finite()) {
        return Err(format!("observation value {i} is not finite ({x})"));
    }
    Ok(obs)
}

/// A step reply: reward, terminated, truncated, observation.
pub fn parse_step(payload: &[u8], dim: usize) -> Result<(f64, bool, bool, Vec<f32>), String> {
    if payload.len() < 10 {
        return Err(format!(
            "step reply of {} bytes is too short",
            payload.len()
        ));
    }
    let reward = f64::from_le_bytes(payload[..8].try_into().expect("8 bytes"));
    if !reward.is_finite() {
        return Err(format!("reward is not finite ({reward})"));
    }
    let flag = |b: u8| match b {
        0 => Ok(false),
        1 => Ok(true),
        b => Err(format!("flag byte {b} is not 0 or 1")),
    };
    let (terminated, truncated) = (flag(payload[8])?, flag(payload[9])?);
    Ok((
        reward,
        terminated,
        truncated,
        parse_obs(&payload[10..], dim)?,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_are_length_prefixed() {
        let r = reset_request(7);
        assert_eq!(&r[..4], &9u32.to_le_bytes());
        assert_eq!(r[4], b'R');
        assert_eq!(&r[5..], &7u64.to_le_bytes());
        let s = step_request(&Action::Continuous(vec![1.0, -2.0]));
        assert_eq!(&s[..4], &9u32.to_le_bytes());
        assert_eq!(&s[5..9], &1.0f32.to_le_bytes());
        assert_eq!(
            &step_request(&Action::Discrete(3))[5..],
            &3i64.to_le_bytes()
        );
    }

    #[test]
    fn replies_are_checked() {
        assert_eq!(split_reply(&[0, 9]).unwrap(), Ok(&[9u8][..]));
        assert_eq!(split_reply(b"\x01boom").unwrap(), Err("boom".to_string()));
        assert!(split_reply(&[]).is_err() && split_reply(&[2]).is_err());
        let obs: Vec<u8> = [1.0f32, 2.0].iter().flat_map(|x| x.to_le_bytes()).collect();
        assert_eq!(parse_obs(&obs, 2).unwrap(), vec![1.0, 2.0]);
        assert!(parse_obs(&obs, 3).unwrap_err().contains("expected 3"));
        let nan: Vec<u8> = [1.0f32, f32::NAN]
            .iter()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        assert!(parse_obs(&nan, 2).unwrap_err().contains("not finite"));
        let mut step = 1.5f64.to_le_bytes().to_vec();
        step.extend_from_slice(&[1, 0]);
        step.extend_from_slice(&obs);
        assert_eq!(
            parse_step(&step, 2).unwrap(),
            (1.5, true, false, vec![1.0, 2.0])
        );
        step[9] = 7;
        assert!(parse_step(&step, 2).is_err());
        assert!(parse_step(&step[..5], 2).is_err());
    }

    #[test]
    fn spaces_map_null_bounds_to_infinity() {
        let reply = br#"{"observation_space": {"box": {"low": [null, -1.0], "high": [null, 1.0]}},
                         "action_space": {"discrete": 2}, "max_episode_steps": 500}"#;
        let (o, a, h) = parse_spaces(reply).unwrap();
        assert_eq!(
            o,
            Space::Box {
                low: vec![f32::NEG_INFINITY, -1.0],
                high: vec![f32::INFINITY, 1.0]
            }
        );
        assert_eq!((a, h), (Space::Discrete { n: 2 }, Some(500)));
        assert!(parse_spaces(br#"{"observation_space": {}}"#).is_err());
        assert!(parse_spaces(b"nope").is_err());
    }
}
