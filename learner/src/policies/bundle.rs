//! Several models' safetensors files as one file: every tensor of part `name` is stored as
//! `name/<tensor>`, and each part's metadata as a JSON object under the metadata key `name`. The
//! header is written in sorted order (not with `safetensors::serialize`, whose header follows a
//! `HashMap`'s random order), so the same models always give the same bytes.

use std::collections::BTreeMap;

use safetensors::SafeTensors;
use serde_json::{Map, Value, json};
use stagger_core::{FitError, Model};

/// One file holding every part (`(name, safetensors bytes)`), with `format` in its metadata.
pub fn bundle_safetensors(format: &str, parts: &[(String, Vec<u8>)]) -> Result<Vec<u8>, FitError> {
    let bad = |e: safetensors::SafeTensorError| FitError::Backend(format!("safetensors: {e}"));
    let mut metadata = BTreeMap::new();
    metadata.insert("format".to_string(), format.to_string());
    metadata.insert("parts".to_string(), parts.len().to_string());
    // (name, dtype, shape, bytes), sorted by name.
    let mut tensors: BTreeMap<String, (String, Vec<usize>, &[u8])> = BTreeMap::new();
    for (name, bytes) in parts {
        let (_, meta) = SafeTensors::read_metadata(bytes).map_err(bad)?;
        let part_meta: BTreeMap<String, String> = meta
            .metadata()
            .clone()
            .unwrap_or_default()
            .into_iter()
            .collect();
        let part_meta =
            serde_json::to_string(&part_meta).map_err(|e| FitError::Backend(e.to_string()))?;
        metadata.insert(name.clone(), part_meta);
        let file = SafeTensors::deserialize(bytes).map_err(bad)?;
        for (tensor, view) in file.tensors() {
            tensors.insert(
                format!("{name}/{tensor}"),
                (
                    format!("{:?}", view.dtype()),
                    view.shape().to_vec(),
                    view.data(),
                ),
            );
        }
    }
    let mut header = Map::new();
    header.insert(
        "__metadata__".into(),
        Value::Object(
            metadata
                .into_iter()
                .map(|(k, v)| (k, Value::String(v)))
                .collect(),
        ),
    );
    let mut offset = 0usize;
    for (name, (dtype, shape, data)) in &tensors {
        let end = offset + data.len();
        header.insert(
            name.clone(),
            json!({"dtype": dtype, "shape": shape, "data_offsets": [offset, end]}),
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
    for (_, _, data) in tensors.values() {
        out.extend_from_slice(data);
    }
    // The file must read back as safetensors.
    SafeTensors::deserialize(&out).map_err(bad)?;
    Ok(out)
}

/// The models' files as one, model `i` under `{prefix}.{i}`.
pub fn bundle_models<'a>(
    format: &str,
    prefix: &str,
    models: impl IntoIterator<Item = (usize, &'a dyn Model)>,
) -> Result<Vec<u8>, FitError> {
    let parts = models
        .into_iter()
        .map(|(i, m)| Ok((format!("{prefix}.{i}"), m.to_safetensors()?)))
        .collect::<Result<Vec<_>, FitError>>()?;
    bundle_safetensors(format, &parts)
}
