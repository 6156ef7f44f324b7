//! Where class models live: an `object_store` store (a local directory by default, any
//! S3-compatible URL in a larger deployment) holding one safetensors object per version at
//! `models/{class}/{kind}/v{version:012}.safetensors`, its `ModelInfo` in the file's metadata.
//!
//! Writes are whole-object puts with `PutMode::Create`: a reader never sees a partial model
//! (object_store stages local files and renames them; S3 puts are atomic), an acknowledged
//! version is never overwritten (on S3 the put carries `If-None-Match: *`, so two registries on
//! one bucket cannot overwrite each other either), and the local store fsyncs before it
//! acknowledges. The index of versions is rebuilt from the store at start-up, so a restart keeps
//! every version.
//!
//! S3 (`s3://bucket/prefix`, feature `s3`, on by default) is configured by the usual `AWS_*`
//! variables (`AWS_ENDPOINT_URL`, `AWS_ALLOW_HTTP`, `AWS_REGION`, `AWS_ACCESS_KEY_ID`, …) and by
//! `--store-option key=value` pairs, which win over the variables. Calls retry briefly (see
//! [`S3_RETRY_TIMEOUT`]) so a store that blips is ridden over and one that is down fails fast
//! with UNAVAILABLE instead of holding a publication for minutes.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Duration;

use futures::TryStreamExt;
use object_store::local::LocalFileSystem;
use object_store::path::Path;
use object_store::{ObjectStore, ObjectStoreExt, PutMode, PutPayload};
use paprl_proto::v1::ModelInfo;

use crate::error::RegistryError;

/// Key of a model line: (class, kind).
pub type Line = (String, String);

pub struct ModelStore {
    store: Arc<dyn ObjectStore>,
    describe: String,
}

/// The metadata key holding the `ModelInfo` JSON in every stored file.
pub const INFO_KEY: &str = "paprl.model_info";

/// How long one S3 call may keep retrying (connection refused, 5xx, timeouts) before it fails.
pub const S3_RETRY_TIMEOUT: Duration = Duration::from_secs(5);
/// Retries of one S3 call within [`S3_RETRY_TIMEOUT`] (backoff from 100 ms, doubling).
pub const S3_MAX_RETRIES: usize = 4;
/// One S3 request's own deadline, and its connect deadline.
pub const S3_REQUEST_TIMEOUT: Duration = Duration::from_secs(20);
pub const S3_CONNECT_TIMEOUT: Duration = Duration::from_secs(2);

/// One `--store-option key=value`: an object-store setting (e.g. `aws_endpoint=http://…`).
/// Its value never appears in `Debug` output: it may be a secret key.
#[derive(Clone, PartialEq, Eq)]
pub struct StoreOption {
    pub key: String,
    pub value: String,
}

impl std::fmt::Debug for StoreOption {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}=<redacted>", self.key)
    }
}

impl std::str::FromStr for StoreOption {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.split_once('=') {
            Some((k, v)) if !k.trim().is_empty() => {
                Ok(StoreOption { key: k.trim().to_ascii_lowercase(), value: v.to_string() })
            }
            _ => Err(format!("expected key=value (e.g. aws_endpoint=http://127.0.0.1:9000), got {s:?}")),
        }
    }
}

pub fn object_path(class: &str, kind: &str, version: u64) -> Path {
    Path::from(format!("models/{class}/{kind}/v{version:012}.safetensors"))
}

impl ModelStore {
    /// A directory path or `file://…` opens a local store (created if missing); `s3://bucket/prefix`
    /// an S3 store (see the module docs); other URLs go through `object_store::parse_url_opts`.
    /// Nothing is contacted yet: [`ModelStore::load_index`] is the first call.
    pub fn open(location: &str, options: &[StoreOption]) -> Result<ModelStore, RegistryError> {
        let err = |e: String| RegistryError::Open(location.to_string(), e);
        let dir = match location.strip_prefix("file://") {
            Some(p) => Some(std::path::PathBuf::from(p)),
            None if !location.contains("://") => Some(std::path::PathBuf::from(location)),
            None => None,
        };
        if let Some(dir) = dir {
            std::fs::create_dir_all(&dir).map_err(|e| err(e.to_string()))?;
            let fs = LocalFileSystem::new_with_prefix(&dir).map_err(|e| err(e.to_string()))?.with_fsync(true);
            return Ok(ModelStore { store: Arc::new(fs), describe: dir.display().to_string() });
        }
        let url = url::Url::parse(location).map_err(|e| err(e.to_string()))?;
        #[cfg(feature = "s3")]
        if matches!(url.scheme(), "s3" | "s3a") {
            let store = open_s3(&url, options)?;
            let prefix = Path::from_url_path(url.path()).map_err(|e| err(e.to_string()))?;
            return Ok(ModelStore::prefixed(Arc::new(store), prefix, location));
        }
        let opts = options.iter().map(|o| (o.key.as_str(), o.value.as_str()));
        let (store, prefix) = object_store::parse_url_opts(&url, opts).map_err(|e| err(e.to_string()))?;
        Ok(ModelStore::prefixed(Arc::from(store), prefix, location))
    }

    /// `store` seen from under `prefix` (the URL's path), when there is one.
    fn prefixed(store: Arc<dyn ObjectStore>, prefix: Path, location: &str) -> ModelStore {
        let store: Arc<dyn ObjectStore> = if prefix.as_ref().is_empty() {
            store
        } else {
            Arc::new(object_store::prefix::PrefixStore::new(store, prefix))
        };
        ModelStore { store, describe: location.to_string() }
    }

    pub fn describe(&self) -> &str {
        &self.describe
    }

    /// Every stored version, by line, in version order.
    pub async fn load_index(&self) -> Result<BTreeMap<Line, Vec<ModelInfo>>, RegistryError> {
        let prefix = Path::from("models");
        let metas: Vec<_> = self.store.list(Some(&prefix)).try_collect().await?;
        let mut index: BTreeMap<Line, Vec<ModelInfo>> = BTreeMap::new();
        for meta in metas {
            if !meta.location.as_ref().ends_with(".safetensors") {
                continue; // staging files of an interrupted local put
            }
            let bytes = self.store.get(&meta.location).await?.bytes().await?;
            let info = info_of(&bytes).map_err(|e| RegistryError::Corrupt(meta.location.to_string(), e.to_string()))?;
            index.entry((info.class_name.clone(), info.kind.clone())).or_default().push(info);
        }
        for v in index.values_mut() {
            v.sort_by_key(|i| i.version);
        }
        Ok(index)
    }

    /// Stores a new version; fails if that version exists (it never overwrites).
    pub async fn put(&self, info: &ModelInfo, bytes: Vec<u8>) -> Result<(), RegistryError> {
        let path = object_path(&info.class_name, &info.kind, info.version);
        self.store.put_opts(&path, PutPayload::from(bytes), PutMode::Create.into()).await?;
        Ok(())
    }

    pub async fn get(&self, class: &str, kind: &str, version: u64) -> Result<Vec<u8>, RegistryError> {
        let path = object_path(class, kind, version);
        Ok(self.store.get(&path).await?.bytes().await?.to_vec())
    }
}

/// An S3 store: `AWS_*` variables, then the options; brief retries and bounded timeouts.
#[cfg(feature = "s3")]
fn open_s3(url: &url::Url, options: &[StoreOption]) -> Result<object_store::aws::AmazonS3, RegistryError> {
    let err = |e: String| RegistryError::Open(url.to_string(), e);
    use object_store::ClientConfigKey;
    use object_store::aws::{AmazonS3Builder, AmazonS3ConfigKey};
    // Timeouts as settings (not `with_client_options`, which would replace what the variables
    // set, such as AWS_ALLOW_HTTP); the variables and options below may override them.
    let secs = |d: Duration| format!("{}s", d.as_secs());
    let mut b = AmazonS3Builder::new()
        .with_config(AmazonS3ConfigKey::Client(ClientConfigKey::Timeout), secs(S3_REQUEST_TIMEOUT))
        .with_config(AmazonS3ConfigKey::Client(ClientConfigKey::ConnectTimeout), secs(S3_CONNECT_TIMEOUT));
    for (k, v) in std::env::vars() {
        if k.starts_with("AWS_")
            && let Ok(key) = k.to_ascii_lowercase().parse::<AmazonS3ConfigKey>()
        {
            b = b.with_config(key, v);
        }
    }
    b = b.with_url(url.as_str());
    for o in options {
        let key: AmazonS3ConfigKey = o.key.parse().map_err(|_| {
            err(format!(
                "--store-option {}: not an S3 setting (e.g. aws_endpoint, aws_allow_http, aws_region, \
                 aws_access_key_id)",
                o.key
            ))
        })?;
        b = b.with_config(key, &o.value);
    }
    let retry = object_store::RetryConfig {
        backoff: object_store::BackoffConfig::default(),
        max_retries: S3_MAX_RETRIES,
        retry_timeout: S3_RETRY_TIMEOUT,
    };
    b.with_retry(retry).build().map_err(|e| err(e.to_string()))
}

/// The `ModelInfo` a stored file carries in its metadata.
pub fn info_of(bytes: &[u8]) -> Result<ModelInfo, RegistryError> {
    let corrupt = |e: String| RegistryError::Internal(e);
    let (_, header) = safetensors::SafeTensors::read_metadata(bytes).map_err(|e| corrupt(e.to_string()))?;
    let meta = header.metadata().clone().unwrap_or_default();
    let json = meta.get(INFO_KEY).ok_or_else(|| corrupt("no model info in its metadata".into()))?;
    let v: StoredInfo = serde_json::from_str(json).map_err(|e| corrupt(e.to_string()))?;
    Ok(v.into())
}

/// `ModelInfo` as JSON in the file (prost messages are not serde types).
#[derive(serde::Serialize, serde::Deserialize)]
pub struct StoredInfo {
    pub class_name: String,
    pub kind: String,
    pub version: u64,
    pub metadata_json: String,
    pub created_unix_ms: u64,
    pub producer_object_id: u64,
    pub trust_factor: f64,
    pub loss: f64,
    pub size_bytes: u64,
}

impl From<StoredInfo> for ModelInfo {
    fn from(s: StoredInfo) -> ModelInfo {
        ModelInfo {
            class_name: s.class_name,
            kind: s.kind,
            version: s.version,
            metadata_json: s.metadata_json,
            created_unix_ms: s.created_unix_ms,
            producer_object_id: s.producer_object_id,
            trust_factor: s.trust_factor,
            loss: s.loss,
            size_bytes: s.size_bytes,
        }
    }
}

impl From<&ModelInfo> for StoredInfo {
    fn from(s: &ModelInfo) -> StoredInfo {
        StoredInfo {
            class_name: s.class_name.clone(),
            kind: s.kind.clone(),
            version: s.version,
            metadata_json: s.metadata_json.clone(),
            created_unix_ms: s.created_unix_ms,
            producer_object_id: s.producer_object_id,
            trust_factor: s.trust_factor,
            loss: s.loss,
            size_bytes: s.size_bytes,
        }
    }
}
