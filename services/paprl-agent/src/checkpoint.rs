//! Model and checkpoint files: named f32 tensors in safetensors, with string metadata, written
//! atomically (temp file in the same directory, fsync, rename, fsync of the directory) so that a
//! reader or a restart never sees a partial file.

use std::collections::HashMap;
use std::io::Write;
use std::path::Path;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::error::AgentError;
use crate::model::NamedTensor;

/// Largest file accepted, bytes (a 10,000-interaction replay and three 64-wide MLPs are ~2 MB).
pub const MAX_FILE_BYTES: u64 = 256 << 20;

/// The contents of a file.
pub struct File {
    pub tensors: HashMap<String, NamedTensor>,
    pub metadata: HashMap<String, String>,
}

/// Encodes tensors and metadata as safetensors bytes.
pub fn encode(tensors: &[NamedTensor], metadata: HashMap<String, String>) -> Result<Vec<u8>, AgentError> {
    let bytes: Vec<Vec<u8>> = tensors.iter().map(|t| t.data.iter().flat_map(|x| x.to_le_bytes()).collect()).collect();
    let views = tensors
        .iter()
        .zip(&bytes)
        .map(|(t, b)| TensorView::new(Dtype::F32, t.shape.clone(), b).map(|v| (t.name.clone(), v)))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| AgentError::Format(e.to_string()))?;
    safetensors::serialize(views, Some(metadata)).map_err(|e| AgentError::Format(e.to_string()))
}

/// Decodes safetensors bytes; every tensor must be f32.
pub fn decode(bytes: &[u8]) -> Result<File, AgentError> {
    if bytes.len() as u64 > MAX_FILE_BYTES {
        return Err(AgentError::TooLarge(bytes.len() as u64, MAX_FILE_BYTES));
    }
    let st = SafeTensors::deserialize(bytes).map_err(|e| AgentError::Format(e.to_string()))?;
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| AgentError::Format(e.to_string()))?;
    let metadata = header.metadata().clone().unwrap_or_default();
    let mut tensors = HashMap::new();
    for (name, view) in st.tensors() {
        if view.dtype() != Dtype::F32 {
            return Err(AgentError::Format(format!("tensor {name} is {:?}; expected F32", view.dtype())));
        }
        let data: Vec<f32> =
            view.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        tensors.insert(name.clone(), NamedTensor { name, shape: view.shape().to_vec(), data });
    }
    Ok(File { tensors, metadata })
}

/// Reads and decodes a file; the error names the path.
pub fn read(path: &Path) -> Result<File, AgentError> {
    let go = || {
        let len = std::fs::metadata(path)?.len();
        if len > MAX_FILE_BYTES {
            return Err(AgentError::TooLarge(len, MAX_FILE_BYTES));
        }
        decode(&std::fs::read(path)?)
    };
    go().map_err(|e| e.at(path))
}

/// Writes atomically: a crash leaves either the old file or the new one.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), AgentError> {
    write_atomic_inner(path, bytes).map_err(|e| e.at(path))
}

fn write_atomic_inner(path: &Path, bytes: &[u8]) -> Result<(), AgentError> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir)?;
    let tmp = dir.join(format!(".{}.tmp", path.file_name().and_then(|n| n.to_str()).unwrap_or("file")));
    {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, path)?;
    // Persist the rename itself.
    if let Ok(d) = std::fs::File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_corrupt_files() {
        let t =
            vec![NamedTensor { name: "a".into(), shape: vec![2, 2], data: vec![1.0, -2.0, 3.5, f32::MIN_POSITIVE] }];
        let mut meta = HashMap::new();
        meta.insert("k".to_string(), "v".to_string());
        let bytes = encode(&t, meta).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("sub/m.safetensors");
        write_atomic(&p, &bytes).unwrap();
        let f = read(&p).unwrap();
        assert_eq!(f.tensors["a"], t[0]);
        assert_eq!(f.metadata["k"], "v");
        assert!(matches!(decode(&bytes[..bytes.len() - 3]), Err(AgentError::Format(_))));
        assert!(matches!(decode(b"garbage"), Err(AgentError::Format(_))));
    }
}
