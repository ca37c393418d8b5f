//! `keyest`: every role and tool of the project as one command.
//!
//! `up` runs the whole cluster on one machine; `learner`, `worker` and `agent` run its roles as
//! separate processes or containers, `router` joins them across hosts, `status` lists them; `train` trains in one process; `metrics` reads a running
//! learner; `sim` runs the simulator alone; `play` records a policy for Foxglove; `export`
//! writes it as ONNX; `eval`, `saliency` and `compare` are the paper's analysis; `keygen` and
//! `certs` make the keys that sign weights and the certificates of mutual TLS. Every flag is defined once (`args`) and the same precedence holds everywhere:
//! flag, then `KEYEST_*` variable, then config file, then default.

mod analysis;
mod args;
mod keys;
mod metrics;
mod roles;
mod router;
mod sim;
mod train;
mod up;

use anyhow::Result;
use clap::{Parser, Subcommand};

#[derive(Parser, Debug)]
#[command(
    version,
    about = "keyest: train key-estimation humanoid locomotion policies on a Zenoh cluster",
    after_help = "Precedence of every setting: flag > KEYEST_* variable > config file > default."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// The cluster on one machine: learner, actor workers and a simulated robot agent over
    /// Zenoh on loopback.
    Up(up::Up),
    /// Train in one process, without Zenoh.
    Train(train::Train),
    /// The PPO learner service: trajectory chunks in, weights and metrics out.
    Learner(roles::Learner),
    /// An actor worker: rollouts of the newest weights, published as trajectory chunks.
    Worker(roles::Worker),
    /// A robot agent: the policy at 100 Hz on a simulated or real robot, weights hot-swapped.
    Agent(roles::Agent),
    /// A Zenoh router for a cluster across containers or hosts, with an optional HTTP face.
    Router(router::Router),
    /// Live metrics of a running learner, as tables.
    Metrics(metrics::Metrics),
    /// The live processes of a run; with --role and --id, a health check (exit 1 if absent).
    Status(metrics::Status),
    /// Simulated episodes under a stand-in controller, printed (and recorded to MCAP).
    Sim(sim::Sim),
    /// The paper's evaluation protocol for one weights file.
    Eval(analysis::Eval),
    /// One robot driven by a weights file through a command script, recorded to MCAP (Foxglove).
    Play(analysis::Play),
    /// The actor of a weights file as an ONNX model, to run it outside keyest.
    Export(analysis::Export),
    /// Integrated-gradients saliency of one weights file.
    Saliency(analysis::Saliency),
    /// Linear probes of the randomized robot parameters from a policy's latent and last hidden
    /// layer: what the actor knows of the robot it runs on.
    Probe(analysis::Probe),
    /// Train, evaluate and tabulate the six variants over several seeds (resumable).
    Compare(analysis::Compare),
    /// An Ed25519 key pair: the learner signs weights, workers and agents trust its public key.
    Keygen(keys::Keygen),
    /// A CA and one certificate per role, with each role's Zenoh config for mutual TLS.
    Certs(keys::Certs),
}

/// glibc's allocator gives a freed block back to the kernel when it is over the mmap threshold,
/// or when the heap's free top passes the trim threshold; the next allocation of the same
/// size then faults its pages in and has the kernel zero them again. An iteration of training
/// allocates and frees the same buffers (observations per step, a mini-batch's activations)
/// hundreds of times: at 98,304 samples an iteration that cost a million page faults and a
/// fifth of the CPU time in the kernel (docs/benchmarks.md, "Batch scale"). Blocks up to
/// glibc's largest mmap threshold (32 MiB) now stay in the heap and the heap keeps up to 1 GiB
/// free; the larger buffers (the rollout, a mini-batch's histories) are reused by the learner
/// itself. Memory is then held at the iteration's peak instead of returned between steps.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn keep_freed_memory_for_reuse() {
    // SAFETY: mallopt only changes allocator parameters; called before any thread starts.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn keep_freed_memory_for_reuse() {}

fn main() -> Result<()> {
    keep_freed_memory_for_reuse();
    keyest_net::init_logging();
    match Cli::parse().command {
        Command::Up(a) => up::up(a),
        Command::Train(a) => train::train(a),
        Command::Learner(a) => roles::learner(a),
        Command::Worker(a) => roles::worker(a),
        Command::Agent(a) => roles::agent(a),
        Command::Router(a) => router::router(a),
        Command::Metrics(a) => metrics::metrics(a),
        Command::Status(a) => metrics::status(a),
        Command::Sim(a) => sim::sim(a),
        Command::Eval(a) => analysis::eval(a),
        Command::Play(a) => analysis::play(a),
        Command::Export(a) => analysis::export(a),
        Command::Saliency(a) => analysis::saliency(a),
        Command::Probe(a) => analysis::probe(a),
        Command::Compare(a) => analysis::compare(a),
        Command::Keygen(a) => keys::keygen(a),
        Command::Certs(a) => keys::certs(a),
    }
}
