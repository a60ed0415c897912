//! Safetensors files written canonically: the header's metadata sorted by key and the tensors in
//! the order given, so the same values always give the same bytes (`safetensors::serialize` orders
//! its header by a `HashMap`, which differs from run to run). Every model's `to_safetensors` writes
//! through here.

use std::collections::BTreeMap;

use serde_json::{Map, Value, json};

use crate::policy::FitError;

/// One tensor of a file: its name, safetensors dtype name (`F32`, `U8`, ...), shape and
/// little-endian bytes.
pub struct RawTensor<'a> {
    /// Name in the header.
    pub name: String,
    /// Safetensors dtype name.
    pub dtype: &'a str,
    /// Shape.
    pub shape: Vec<usize>,
    /// The values' bytes, little-endian.
    pub data: std::borrow::Cow<'a, [u8]>,
}

/// The bytes of a safetensors file of `tensors` (in this order) and `meta`.
pub fn canonical_safetensors(
    tensors: &[RawTensor<'_>],
    meta: &BTreeMap<String, String>,
) -> Result<Vec<u8>, FitError> {
    let mut header = Map::new();
    header.insert(
        "__metadata__".into(),
        Value::Object(
            meta.iter()
                .map(|(k, v)| (k.clone(), Value::String(v.clone())))
                .collect(),
        ),
    );
    let mut offset = 0usize;
    for t in tensors {
        let end = offset + t.data.len();
        header.insert(
            t.name.clone(),
            json!({"dtype": t.dtype, "shape": t.shape, "data_offsets": [offset, end]}),
        );
        offset = end;
    }
    let mut head =
        serde_json::to_vec(&Value::Object(header)).map_err(|e| FitError::Backend(e.to_string()))?;
    while head.len() % 8 != 0 {
        head.push(b' ');
    }
    let mut out = Vec::with_capacity(8 + head.len() + offset);
    out.extend_from_slice(&(head.len() as u64).to_le_bytes());
    out.extend_from_slice(&head);
    for t in tensors {
        out.extend_from_slice(&t.data);
    }
    Ok(out)
}
