//! Several models' safetensors files as one file: every tensor of part `name` is stored as
//! `name/<tensor>`, and each part's metadata as a JSON object under the metadata key `name`.

use std::collections::HashMap;

use safetensors::SafeTensors;
use safetensors::tensor::TensorView;
use stagger_core::FitError;

/// One file holding every part (`(name, safetensors bytes)`), with `format` in its metadata.
pub fn bundle_safetensors(format: &str, parts: &[(String, Vec<u8>)]) -> Result<Vec<u8>, FitError> {
    let bad = |e: safetensors::SafeTensorError| FitError::Backend(format!("safetensors: {e}"));
    let parsed: Vec<(&str, SafeTensors<'_>, HashMap<String, String>)> = parts
        .iter()
        .map(|(name, bytes)| {
            let (_, meta) = SafeTensors::read_metadata(bytes).map_err(bad)?;
            let meta = meta.metadata().clone().unwrap_or_default();
            Ok((
                name.as_str(),
                SafeTensors::deserialize(bytes).map_err(bad)?,
                meta,
            ))
        })
        .collect::<Result<_, FitError>>()?;
    let mut views: Vec<(String, TensorView<'_>)> = Vec::new();
    let mut metadata = HashMap::new();
    metadata.insert("format".to_string(), format.to_string());
    metadata.insert("parts".to_string(), parts.len().to_string());
    for (name, tensors, meta) in &parsed {
        for (tensor, view) in tensors.tensors() {
            let view =
                TensorView::new(view.dtype(), view.shape().to_vec(), view.data()).map_err(bad)?;
            views.push((format!("{name}/{tensor}"), view));
        }
        let meta = serde_json::to_string(meta).map_err(|e| FitError::Backend(e.to_string()))?;
        metadata.insert((*name).to_string(), meta);
    }
    views.sort_by(|a, b| a.0.cmp(&b.0));
    safetensors::serialize(views, Some(metadata)).map_err(bad)
}
