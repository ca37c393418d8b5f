//! Key expressions of the cluster (docs/cluster.md's table). `run` and ids must be single chunks
//! (no `/`, `*`, `$`, `?`, `#`); [`check_chunk`] says so.

/// Trajectory chunks of one worker.
pub fn traj(run: &str, worker: &str) -> String {
    format!("keyest/{run}/traj/{worker}")
}
/// Every worker's chunks.
pub fn traj_all(run: &str) -> String {
    format!("keyest/{run}/traj/*")
}
/// Weights broadcast.
pub fn weights(run: &str) -> String {
    format!("keyest/{run}/weights")
}
/// Queryable that serves the newest weights to late joiners.
pub fn weights_latest(run: &str) -> String {
    format!("keyest/{run}/weights/latest")
}
/// Per-iteration metrics stream.
pub fn metrics(run: &str) -> String {
    format!("keyest/{run}/metrics")
}
/// The learner's metrics queryable (`latest`, `history`, `workers`, `dropped`).
pub fn metrics_query(run: &str) -> String {
    format!("keyest/{run}/metrics/**")
}
pub fn metrics_item(run: &str, item: &str) -> String {
    format!("keyest/{run}/metrics/{item}")
}
/// Liveliness token and status of one process.
pub fn status(run: &str, role: &str, id: &str) -> String {
    format!("keyest/{run}/status/{role}/{id}")
}
/// Every process's status of one role.
pub fn status_role(run: &str, role: &str) -> String {
    format!("keyest/{run}/status/{role}/*")
}
/// A robot's velocity commands, telemetry, status, and (Zenoh bridge) state and targets.
pub fn robot(id: &str, what: &str) -> String {
    format!("keyest/robot/{id}/{what}")
}

/// `Err` naming the problem when `s` cannot be one key-expression chunk.
pub fn check_chunk(what: &str, s: &str) -> Result<(), String> {
    if s.is_empty()
        || !s
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
    {
        return Err(format!(
            "{what} {s:?} must be 1-64 characters of [A-Za-z0-9_-] (it becomes a Zenoh key chunk)"
        ));
    }
    if s.len() > crate::wire::MAX_ID_LEN {
        return Err(format!("{what} {s:?} is longer than 64 characters"));
    }
    Ok(())
}
