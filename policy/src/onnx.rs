//! The actor as an ONNX model, to run a trained policy outside keyest (`keyest export`).
//!
//! The graph is exactly what [`crate::SingleStepActor`] computes: the raw 50-frame history is
//! normalized with the file's frame statistics and clipped, the encoder gives
//! `[estimates | latent mean | latent log-variance]`, and the backbone takes
//! `[current frame | latent mean | estimates]` to the 12 action means (no sampling).
//! Input `history` `[N, 2450]` (oldest frame first); outputs `action_mean` `[N, 12]` and, for
//! variants with explicit estimates, `estimates` `[N, E]` in the privileged layout's scaled
//! units. Opset 13, only Sub, Mul, Clip, Gemm, Elu, Slice and Concat. The model's metadata
//! says how to drive it: the weights' control constants (`keyest.control`: default pose,
//! action scale and clip, PD gains, rates, gait ranges) and the frame layout
//! (`keyest.frame_layout`: each field's offset and scale), which `tools/sim2sim_mujoco.py` reads.
//!
//! ONNX files are protocol buffers; the few messages needed are written here by hand
//! (field numbers of onnx.proto) rather than pulling in a protobuf code generator.

use crate::networks::{Mlp, HISTORY_DIM};
use crate::PolicyWeights;
use keyest_proto::{frame, NUM_JOINTS};

/// ONNX IR version 8 (ONNX 1.10+), default-domain opset 13.
const IR_VERSION: u64 = 8;
const OPSET: u64 = 13;
/// TensorProto.DataType.
const FLOAT: u64 = 1;
const INT64: u64 = 7;

/// A protocol-buffer message under construction.
#[derive(Default)]
struct Msg(Vec<u8>);

impl Msg {
    fn varint(&mut self, mut v: u64) {
        while v >= 0x80 {
            self.0.push((v as u8) | 0x80);
            v >>= 7;
        }
        self.0.push(v as u8);
    }
    fn key(&mut self, field: u64, wire: u64) {
        self.varint((field << 3) | wire);
    }
    fn int(&mut self, field: u64, v: u64) -> &mut Self {
        self.key(field, 0);
        self.varint(v);
        self
    }
    fn bytes(&mut self, field: u64, b: &[u8]) -> &mut Self {
        self.key(field, 2);
        self.varint(b.len() as u64);
        self.0.extend_from_slice(b);
        self
    }
    fn str(&mut self, field: u64, s: &str) -> &mut Self {
        self.bytes(field, s.as_bytes())
    }
    fn msg(&mut self, field: u64, m: &Msg) -> &mut Self {
        self.bytes(field, &m.0)
    }
    fn float(&mut self, field: u64, v: f32) -> &mut Self {
        self.key(field, 5);
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
}

/// A float or int64 initializer (TensorProto: dims 1, data_type 2, name 8, raw_data 9).
fn tensor(name: &str, dims: &[usize], data: &[f32]) -> Msg {
    let mut t = Msg::default();
    for &d in dims {
        t.int(1, d as u64);
    }
    t.int(2, FLOAT).str(8, name);
    let raw: Vec<u8> = data.iter().flat_map(|x| x.to_le_bytes()).collect();
    t.bytes(9, &raw);
    t
}

fn tensor_i64(name: &str, data: &[i64]) -> Msg {
    let mut t = Msg::default();
    t.int(1, data.len() as u64).int(2, INT64).str(8, name);
    let raw: Vec<u8> = data.iter().flat_map(|x| x.to_le_bytes()).collect();
    t.bytes(9, &raw);
    t
}

/// A graph input or output `[N, width]` (ValueInfoProto → TypeProto.Tensor → shape).
fn value_info(name: &str, width: usize) -> Msg {
    let mut batch = Msg::default();
    batch.str(2, "N");
    let mut w = Msg::default();
    w.int(1, width as u64);
    let mut shape = Msg::default();
    shape.msg(1, &batch).msg(1, &w);
    let mut tt = Msg::default();
    tt.int(1, FLOAT).msg(2, &shape);
    let mut ty = Msg::default();
    ty.msg(1, &tt);
    let mut v = Msg::default();
    v.str(1, name).msg(2, &ty);
    v
}

/// The graph being built: nodes, initializers, fresh names.
#[derive(Default)]
struct Graph {
    nodes: Vec<Msg>,
    initializers: Vec<Msg>,
    next: usize,
}

/// An attribute (AttributeProto: name 1, f 2, i 3, type 20: FLOAT 1, INT 2).
enum Attr {
    Float(&'static str, f32),
    Int(&'static str, i64),
}

impl Graph {
    fn fresh(&mut self, stem: &str) -> String {
        self.next += 1;
        format!("{stem}_{}", self.next)
    }
    fn constant(&mut self, stem: &str, dims: &[usize], data: &[f32]) -> String {
        let name = self.fresh(stem);
        self.initializers.push(tensor(&name, dims, data));
        name
    }
    fn constant_i64(&mut self, stem: &str, data: &[i64]) -> String {
        let name = self.fresh(stem);
        self.initializers.push(tensor_i64(&name, data));
        name
    }
    /// A node (NodeProto: input 1, output 2, name 3, op_type 4, attribute 5).
    fn node(&mut self, op: &str, inputs: &[&str], attrs: &[Attr], out: Option<&str>) -> String {
        let out = out.map_or_else(|| self.fresh(&op.to_lowercase()), str::to_string);
        let mut n = Msg::default();
        for i in inputs {
            n.str(1, i);
        }
        n.str(2, &out);
        let name = self.fresh(op);
        n.str(3, &name).str(4, op);
        for a in attrs {
            let mut m = Msg::default();
            match a {
                Attr::Float(k, v) => {
                    m.str(1, k).float(2, *v).int(20, 1);
                }
                Attr::Int(k, v) => {
                    m.str(1, k).int(3, *v as u64).int(20, 2);
                }
            }
            n.msg(5, &m);
        }
        self.nodes.push(n);
        out
    }
    /// `x[:, start..end]`.
    fn columns(&mut self, x: &str, start: usize, end: usize) -> String {
        let s = self.constant_i64("start", &[start as i64]);
        let e = self.constant_i64("end", &[end as i64]);
        let axis = self.constant_i64("axis", &[1]);
        self.node("Slice", &[x, &s, &e, &axis], &[], None)
    }
    /// The MLP's layers: Gemm (x Wᵀ + b), ELU between them; the last output named `out`.
    fn mlp(&mut self, m: &Mlp, x: &str, out: Option<&str>) -> candle_core::Result<String> {
        let mut h = x.to_string();
        let n = m.layers.len();
        for (i, l) in m.layers.iter().enumerate() {
            let w = l.weight.as_tensor();
            let dims = w.dims().to_vec();
            let wname = self.constant("weight", &dims, &w.flatten_all()?.to_vec1::<f32>()?);
            let b = l.bias.as_tensor().to_vec1::<f32>()?;
            let bname = self.constant("bias", &[b.len()], &b);
            let last = i + 1 == n;
            let gemm_out = if last { out } else { None };
            h = self.node(
                "Gemm",
                &[&h, &wname, &bname],
                &[Attr::Int("transB", 1)],
                gemm_out,
            );
            if !last {
                h = self.node("Elu", &[&h], &[Attr::Float("alpha", 1.0)], None);
            }
        }
        Ok(h)
    }
}

/// The actor of `w` as ONNX model bytes.
pub fn export_actor(w: &PolicyWeights) -> candle_core::Result<Vec<u8>> {
    let model = &w.model;
    let est = model.variant.estimate_dim();
    let lat = if model.variant.has_latent() {
        model.config.latent_dim
    } else {
        0
    };
    let mut g = Graph::default();
    // Normalization: the 49-float statistics tiled over the 50 frames.
    let mean: Vec<f32> = w.frame_norm.mean.iter().map(|&m| m as f32).collect();
    let inv = w.frame_norm.inv_std();
    let tile = |v: &[f32]| -> Vec<f32> { (0..HISTORY_DIM).map(|i| v[i % frame::DIM]).collect() };
    let mean = g.constant("frame_mean", &[HISTORY_DIM], &tile(&mean));
    let inv = g.constant("frame_inv_std", &[HISTORY_DIM], &tile(&inv));
    let lo = g.constant("clip_min", &[], &[-w.frame_norm.clip]);
    let hi = g.constant("clip_max", &[], &[w.frame_norm.clip]);
    let centred = g.node("Sub", &["history", &mean], &[], None);
    let scaled = g.node("Mul", &[&centred, &inv], &[], None);
    let x = g.node("Clip", &[&scaled, &lo, &hi], &[], None);
    let enc = g.mlp(&model.encoder, &x, None)?;
    let mut parts = vec![g.columns(&x, HISTORY_DIM - frame::DIM, HISTORY_DIM)];
    if lat > 0 {
        parts.push(g.columns(&enc, est, est + lat));
    }
    if est > 0 {
        let e = g.columns(&enc, 0, est);
        g.node("Identity", &[&e], &[], Some("estimates"));
        parts.push(e);
    }
    let refs: Vec<&str> = parts.iter().map(String::as_str).collect();
    let input = g.node("Concat", &refs, &[Attr::Int("axis", 1)], None);
    g.mlp(&model.backbone, &input, Some("action_mean"))?;

    let mut graph = Msg::default();
    for n in &g.nodes {
        graph.msg(1, n);
    }
    graph.str(2, &format!("keyest_{}_actor", model.variant.name()));
    for t in &g.initializers {
        graph.msg(5, t);
    }
    graph.msg(11, &value_info("history", HISTORY_DIM));
    graph.msg(12, &value_info("action_mean", NUM_JOINTS));
    if est > 0 {
        graph.msg(12, &value_info("estimates", est));
    }
    let mut opset = Msg::default();
    opset.str(1, "").int(2, OPSET);
    let mut m = Msg::default();
    m.int(1, IR_VERSION)
        .str(2, "keyest")
        .str(3, env!("CARGO_PKG_VERSION"))
        .msg(7, &graph)
        .msg(8, &opset);
    for (key, value) in driving_metadata(w) {
        let mut entry = Msg::default();
        entry.str(1, &key).str(2, &value);
        m.msg(14, &entry);
    }
    Ok(m.0)
}

/// Metadata key of the control constants in an exported model (JSON, as in weights files).
pub const CONTROL_METADATA_KEY: &str = "keyest.control";
/// Metadata key of the frame layout (JSON: each observation and command field's name,
/// offset, length and scale, the joint order and the history length).
pub const LAYOUT_METADATA_KEY: &str = "keyest.frame_layout";

/// What a runtime outside keyest needs to build the history the model takes and to turn
/// its actions into joint targets: the file's control constants (when it has them) and the
/// frame layout of this build (the one `layout_sha256` names).
fn driving_metadata(w: &PolicyWeights) -> Vec<(String, String)> {
    use keyest_proto::{command, obs, Field};
    let fields = |fs: &[Field]| -> Vec<serde_json::Value> {
        fs.iter()
            .map(|f| {
                serde_json::json!({
                    "name": f.name, "offset": f.offset, "len": f.len, "scale": f.scale,
                })
            })
            .collect()
    };
    let layout = serde_json::json!({
        "obs": fields(&obs::FIELDS),
        "command": fields(&command::FIELDS),
        "command_offset": frame::COMMAND_OFFSET,
        "frame_dim": frame::DIM,
        "history_frames": HISTORY_DIM / frame::DIM,
        "joint_names": keyest_proto::JOINT_NAMES,
        "layout_sha256": keyest_proto::control::layout_sha256(),
        "variant": w.model.variant.name(),
    });
    let mut out = vec![(LAYOUT_METADATA_KEY.to_string(), layout.to_string())];
    if let Some(c) = &w.control {
        if let Ok(j) = serde_json::to_string(c) {
            out.push((CONTROL_METADATA_KEY.to_string(), j));
        }
    }
    out
}

/// What keyest itself computes for raw `histories` (`n × 2450`): the action means (the robot
/// agent's [`crate::SingleStepActor`]) and the estimates (the candle encoder), `n × 12` and
/// `n × E`: the reference an exported model is checked against.
pub fn reference(
    w: &PolicyWeights,
    histories: &[f32],
) -> candle_core::Result<(Vec<f32>, Vec<f32>)> {
    let n = histories.len() / HISTORY_DIM;
    let mut actor = crate::SingleStepActor::new(w)?;
    let mut actions = Vec::with_capacity(n * NUM_JOINTS);
    for h in histories.chunks_exact(HISTORY_DIM) {
        actions.extend_from_slice(&actor.act(h)?);
    }
    let mut normalized = histories.to_vec();
    w.frame_norm.normalize_in_place(&mut normalized);
    let t = candle_core::Tensor::from_vec(normalized, (n, HISTORY_DIM), &w.model.device)?;
    let estimates = match w.model.encode(&t)?.estimates {
        Some(e) => e.flatten_all()?.to_vec1()?,
        None => Vec::new(),
    };
    Ok((actions, estimates))
}
