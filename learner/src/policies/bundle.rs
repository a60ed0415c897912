//! Several models' safetensors files as one file: every tensor of part `name` is stored as
//! `name/<tensor>`, and each part's metadata as a JSON object under the metadata key `name`,
//! written canonically ([`stagger_core::tensor_file`]): the same models give the same bytes.

use std::collections::BTreeMap;

use safetensors::SafeTensors;
use stagger_core::tensor_file::{RawTensor, canonical_safetensors};
use stagger_core::{FitError, Model};

/// One file holding every part (`(name, safetensors bytes)`), with `format` in its metadata.
pub fn bundle_safetensors(format: &str, parts: &[(String, Vec<u8>)]) -> Result<Vec<u8>, FitError> {
    let bad = |e: safetensors::SafeTensorError| FitError::Backend(format!("safetensors: {e}"));
    let mut metadata = BTreeMap::new();
    metadata.insert("format".to_string(), format.to_string());
    metadata.insert("parts".to_string(), parts.len().to_string());
    // (name, dtype, shape, bytes), sorted by name.
    let mut tensors: BTreeMap<String, (&str, Vec<usize>, &[u8])> = BTreeMap::new();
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
                    dtype_name(view.dtype())?,
                    view.shape().to_vec(),
                    view.data(),
                ),
            );
        }
    }
    let tensors: Vec<RawTensor<'_>> = tensors
        .into_iter()
        .map(|(name, (dtype, shape, data))| RawTensor {
            name,
            dtype,
            shape,
            data: data.into(),
        })
        .collect();
    let out = canonical_safetensors(&tensors, &metadata)?;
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

/// The safetensors name of the dtypes the models write.
fn dtype_name(d: safetensors::Dtype) -> Result<&'static str, FitError> {
    match d {
        safetensors::Dtype::F32 => Ok("F32"),
        safetensors::Dtype::U8 => Ok("U8"),
        other => Err(FitError::Backend(format!(
            "unexpected dtype {other:?} in a part"
        ))),
    }
}
