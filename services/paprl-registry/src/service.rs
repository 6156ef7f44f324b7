//! The `ClassRegistry` gRPC service: versioned class models. Reads are open; `PutModel` needs
//! `authorization: Bearer <token>` when the registry has a token. A refused upload leaves the
//! registry unchanged.
//!
//! Locking: one writer at a time assigns versions (`writer`), while the index itself is locked
//! only for the moments it is read or extended, never across a store call, so readers never wait
//! on a slow store write.

use std::collections::{BTreeMap, HashMap};

use paprl_core::server::BoxStream;
use paprl_proto::v1::class_registry_server::ClassRegistry;
use paprl_proto::v1::*;
use std::sync::RwLock;

use tokio::sync::{Mutex, broadcast};
use tonic::{Request, Response, Status};

use crate::error::RegistryError;
use crate::store::{INFO_KEY, Line, ModelStore, StoredInfo};
use crate::validate;

pub struct RegistryService {
    store: ModelStore,
    index: RwLock<BTreeMap<Line, Vec<ModelInfo>>>,
    /// Held by the one `PutModel` that is choosing and writing a version.
    writer: Mutex<()>,
    token: Option<String>,
    max_upload_bytes: usize,
    events: broadcast::Sender<ModelInfo>,
}

fn now_ms() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64)
}

fn check_class_kind(class: &str, kind: &str) -> Result<(), RegistryError> {
    if class.is_empty() {
        return Err(RegistryError::InvalidArgument(
            "class_name is required; expected one of: rotating-wall, arc-wall".into(),
        ));
    }
    class.parse::<paprl_core::ClassName>().map_err(|e| RegistryError::InvalidArgument(format!("class_name: {e}")))?;
    kind.parse::<paprl_core::ModelKind>()?;
    Ok(())
}

impl RegistryService {
    pub async fn open(
        store: ModelStore,
        token: Option<String>,
        max_upload_bytes: usize,
    ) -> Result<Self, RegistryError> {
        let index = store.load_index().await?;
        let versions: usize = index.values().map(Vec::len).sum();
        tracing::info!(store = store.describe(), lines = index.len(), versions, "registry index loaded");
        let (events, _) = broadcast::channel(256);
        Ok(RegistryService {
            store,
            index: RwLock::new(index),
            writer: Mutex::new(()),
            token: token.filter(|t| !t.is_empty()),
            max_upload_bytes,
            events,
        })
    }

    /// The index for reading (a poisoned lock still holds a consistent map: it is only ever
    /// extended by a push after the store acknowledged).
    fn read_index(&self) -> std::sync::RwLockReadGuard<'_, BTreeMap<Line, Vec<ModelInfo>>> {
        self.index.read().unwrap_or_else(|p| p.into_inner())
    }

    fn latest_version(&self, line: &Line) -> u64 {
        self.read_index().get(line).and_then(|v| v.last()).map_or(0, |i| i.version)
    }

    /// Adds a version the store holds, keeping the line in version order.
    fn learn(&self, info: ModelInfo) {
        let mut index = self.index.write().unwrap_or_else(|p| p.into_inner());
        let v = index.entry((info.class_name.clone(), info.kind.clone())).or_default();
        if !v.iter().any(|i| i.version == info.version) {
            v.push(info);
            v.sort_by_key(|i| i.version);
        }
    }

    /// Writes `weights` as the line's next version. A version already in the store but not in
    /// the index (written by a put whose answer was lost, or by another registry on the same
    /// bucket) is learned and skipped; an answer lost on a put that did land is recognised by
    /// the stored bytes being exactly ours.
    async fn store_next(&self, mut info: ModelInfo, weights: &[u8]) -> Result<ModelInfo, RegistryError> {
        const ATTEMPTS: usize = 16;
        let _writer = self.writer.lock().await;
        let line = (info.class_name.clone(), info.kind.clone());
        let internal = |e: String| RegistryError::Internal(e);
        let st = safetensors::SafeTensors::deserialize(weights).map_err(|e| internal(e.to_string()))?;
        for _ in 0..ATTEMPTS {
            info.version = self.latest_version(&line) + 1;
            info.created_unix_ms = now_ms();
            info.size_bytes = weights.len() as u64;
            // Re-encode with the info in the metadata, keeping the validated tensors as they are.
            let mut meta = HashMap::new();
            meta.insert(
                INFO_KEY.to_string(),
                serde_json::to_string(&StoredInfo::from(&info)).map_err(|e| internal(e.to_string()))?,
            );
            let bytes = safetensors::serialize(st.tensors(), Some(meta)).map_err(|e| internal(e.to_string()))?;
            match self.store.put(&info, bytes.clone()).await {
                Ok(()) => {}
                Err(RegistryError::Backend(object_store::Error::AlreadyExists { .. })) => {
                    let theirs = self.store.get(&line.0, &line.1, info.version).await?;
                    if theirs != bytes {
                        let found = crate::store::info_of(&theirs)?;
                        tracing::warn!(class = %line.0, kind = %line.1, version = found.version,
                            "the store holds a version this registry had not indexed; skipping past it");
                        self.learn(found);
                        continue;
                    }
                    // Ours: a retried request whose first attempt had landed.
                }
                Err(e) => return Err(e),
            }
            self.learn(info.clone());
            return Ok(info);
        }
        Err(RegistryError::Internal(format!(
            "{ATTEMPTS} consecutive versions of {}/{} were taken by other writers; try again",
            line.0, line.1
        )))
    }

    fn authorize<T>(&self, req: &Request<T>) -> Result<(), RegistryError> {
        let Some(token) = &self.token else { return Ok(()) };
        let given = req.metadata().get("authorization").and_then(|v| v.to_str().ok());
        match given {
            Some(v) if v.strip_prefix("Bearer ") == Some(token.as_str()) => Ok(()),
            Some(_) => {
                Err(RegistryError::Unauthenticated("authorization: the bearer token is not this registry's".into()))
            }
            None => Err(RegistryError::Unauthenticated(
                "PutModel needs metadata authorization: Bearer <token> (--token)".into(),
            )),
        }
    }
}

#[tonic::async_trait]
impl ClassRegistry for RegistryService {
    async fn list_classes(&self, _: Request<ListClassesRequest>) -> Result<Response<ListClassesResponse>, Status> {
        let index = self.read_index();
        let mut by_class: BTreeMap<String, Vec<ModelInfo>> = BTreeMap::new();
        for ((class, _), versions) in index.iter() {
            if let Some(latest) = versions.last() {
                by_class.entry(class.clone()).or_default().push(latest.clone());
            }
        }
        let classes = by_class.into_iter().map(|(class_name, latest)| ClassSummary { class_name, latest }).collect();
        Ok(Response::new(ListClassesResponse { classes }))
    }

    async fn get_model(&self, request: Request<GetModelRequest>) -> Result<Response<GetModelResponse>, Status> {
        let r = request.into_inner();
        check_class_kind(&r.class_name, &r.kind)?;
        let info = {
            let index = self.read_index();
            let versions = index.get(&(r.class_name.clone(), r.kind.clone()));
            let found = match (versions, r.version) {
                (Some(v), 0) => v.last(),
                (Some(v), n) => v.iter().find(|i| i.version == n),
                (None, _) => None,
            };
            found.cloned().ok_or_else(|| {
                let have = versions.map_or(0, |v| v.len());
                RegistryError::NotFound(format!(
                    "no {} model of class {} at version {} ({have} versions stored)",
                    r.kind,
                    r.class_name,
                    if r.version == 0 { "latest".to_string() } else { r.version.to_string() }
                ))
            })?
        };
        let weights = self.store.get(&info.class_name, &info.kind, info.version).await?;
        Ok(Response::new(GetModelResponse { info: Some(info), weights }))
    }

    async fn put_model(&self, request: Request<PutModelRequest>) -> Result<Response<PutModelResponse>, Status> {
        self.authorize(&request)?;
        let r = request.into_inner();
        let Some(info) = r.info else {
            return Err(
                RegistryError::InvalidArgument("info is required (class_name, kind, metadata_json)".into()).into()
            );
        };
        if r.weights.len() > self.max_upload_bytes {
            return Err(RegistryError::ResourceExhausted(format!(
                "weights are {} bytes; at most {} (--max-upload-bytes)",
                r.weights.len(),
                self.max_upload_bytes
            ))
            .into());
        }
        check_class_kind(&info.class_name, &info.kind)?;
        // Every stored model must fit the answer GetModel gives, metadata and weights together.
        if info.metadata_json.len() > validate::MAX_METADATA_BYTES {
            return Err(RegistryError::ResourceExhausted(format!(
                "info.metadata_json is {} bytes; at most {}",
                info.metadata_json.len(),
                validate::MAX_METADATA_BYTES
            ))
            .into());
        }
        if info.version != 0 {
            return Err(RegistryError::InvalidArgument(format!(
                "info.version = {}; the registry assigns versions, send 0",
                info.version
            ))
            .into());
        }
        for (field, v) in [("info.trust_factor", info.trust_factor), ("info.loss", info.loss)] {
            if !v.is_finite() {
                return Err(RegistryError::InvalidArgument(format!("{field} = {v} is not finite")).into());
            }
        }
        validate::validate(&info.class_name, &info.kind, &info.metadata_json, &r.weights)?;

        // One writer at a time: versions are assigned in acknowledgement order.
        let info = self.store_next(info, &r.weights).await?;
        tracing::info!(class = %info.class_name, kind = %info.kind, version = info.version, producer = info.producer_object_id, "model stored");
        let _ = self.events.send(info.clone());
        Ok(Response::new(PutModelResponse { info: Some(info) }))
    }

    type WatchModelsStream = BoxStream<ModelInfo>;

    async fn watch_models(
        &self,
        request: Request<WatchModelsRequest>,
    ) -> Result<Response<Self::WatchModelsStream>, Status> {
        let WatchModelsRequest { class_name: class } = request.into_inner();
        if !class.is_empty() {
            class
                .parse::<paprl_core::ClassName>()
                .map_err(|e| RegistryError::InvalidArgument(format!("class_name: {e}")))?;
        }
        let rx = self.events.subscribe();
        let stream = futures::stream::unfold(rx, move |mut rx| {
            let class = class.clone();
            async move {
                loop {
                    match rx.recv().await {
                        Ok(info) if class.is_empty() || info.class_name == class => return Some((Ok(info), rx)),
                        Ok(_) | Err(broadcast::error::RecvError::Lagged(_)) => continue,
                        Err(broadcast::error::RecvError::Closed) => return None,
                    }
                }
            }
        });
        Ok(Response::new(Box::pin(stream)))
    }
}
