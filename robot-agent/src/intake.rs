//! Weights in, off the control loop: the subscriber queues, a validator thread checks and
//! builds the single-step actor, the loop swaps a ready one in between ticks.

use crate::config::AgentConfig;
use crate::controller::Controller;
use crate::report::Shared;
use anyhow::Result;
use keyest_net::zenoh::{self, Wait};
use keyest_policy::{PolicyWeights, Refusal, SingleStepActor, WeightsGate};
use keyest_proto::keys;
use keyest_proto::sign::TrustedKeys;
use keyest_proto::wire::unix_ns;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// A validated policy waiting to be swapped in, already in the loop's single-step form.
struct Ready {
    actor: SingleStepActor,
    published_unix_ns: u64,
}

fn ready(w: &PolicyWeights, published_unix_ns: u64) -> Result<Ready, String> {
    Ok(Ready {
        actor: SingleStepActor::new(w).map_err(|e| e.to_string())?,
        published_unix_ns,
    })
}

/// Weights in: the subscriber only queues Zenoh's buffers; a validator thread decodes,
/// checks (signature, replay, hash, file, variant, control constants) and builds the
/// single-step actor; the loop swaps a ready one in between ticks by moving one pointer.
pub(crate) struct WeightsIntake {
    ready: Arc<Mutex<Option<Ready>>>,
    /// Replaced policies are freed on the validator thread too (megabytes to unmap).
    retire: mpsc::Sender<SingleStepActor>,
    done: Arc<AtomicBool>,
    validator: std::thread::JoinHandle<()>,
    _sub: zenoh::pubsub::Subscriber<()>,
}

/// The validator thread: decodes, verifies and checks each weights message off the control
/// loop, builds the actor of the accepted ones for the loop to swap in, counts refusals by
/// reason, and drops the actors the loop retired (their memory is freed here, not in a tick).
fn spawn_validator(
    mut gate: WeightsGate,
    rx: mpsc::Receiver<zenoh::bytes::ZBytes>,
    retired: mpsc::Receiver<SingleStepActor>,
    ready: Arc<Mutex<Option<Ready>>>,
    shared: Arc<Shared>,
    done: Arc<AtomicBool>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        while !done.load(Ordering::Relaxed) {
            while retired.try_recv().is_ok() {}
            let Ok(bytes) = rx.recv_timeout(Duration::from_millis(20)) else {
                continue;
            };
            let accepted = gate.accept(&bytes.to_bytes()).and_then(|a| {
                a.map(|(msg, w)| self::ready(&w, msg.published_unix_ns))
                    .transpose()
                    .map_err(Refusal::File)
            });
            match accepted {
                Ok(Some(r)) => *ready.lock().unwrap_or_else(|p| p.into_inner()) = Some(r),
                Ok(None) => {}
                Err(e) => {
                    shared.refused.fetch_add(1, Ordering::Relaxed);
                    *shared
                        .refused_by
                        .lock()
                        .unwrap_or_else(|p| p.into_inner())
                        .entry(e.reason().to_string())
                        .or_default() += 1;
                    tracing::warn!("robot agent: weights refused: {e}");
                }
            }
        }
    })
}

impl WeightsIntake {
    pub(crate) fn start(
        cfg: &AgentConfig,
        session: &zenoh::Session,
        control: keyest_proto::control::ControlConstants,
        shared: &Arc<Shared>,
    ) -> Result<Self> {
        let ready: Arc<Mutex<Option<Ready>>> = Arc::new(Mutex::new(None));
        let (tx, rx) = mpsc::sync_channel::<zenoh::bytes::ZBytes>(4);
        let tx_sub = tx.clone();
        let sub = session
            .declare_subscriber(keys::weights(&cfg.run))
            .callback(move |s| {
                let _ = tx_sub.try_send(s.payload().clone());
            })
            .wait()
            .map_err(zenoh_error)?;
        let trusted = TrustedKeys::for_receiver(
            "robot agent",
            &cfg.trusted_keys,
            cfg.allow_unsigned_weights,
        )?;
        if !trusted.enforced() {
            tracing::warn!(
                "robot agent {}: allow_unsigned_weights: weights are not authenticated (any peer can supply them)",
                cfg.robot_id
            );
        }
        let done = Arc::new(AtomicBool::new(false));
        let (retire, retired) = mpsc::channel::<SingleStepActor>();
        let gate = WeightsGate::new(trusted, cfg.variant).expect_control(control.clone());
        let validator = spawn_validator(
            gate,
            rx,
            retired,
            ready.clone(),
            shared.clone(),
            done.clone(),
        );
        if let Some(p) = &cfg.weights_file {
            let w = PolicyWeights::load(p, &candle_core::Device::Cpu, None)?;
            keyest_policy::accept::check_control(&w, Some(&control)).map_err(|e| {
                anyhow::anyhow!(
                    "{}: control constants differ from this robot's: {e}",
                    p.display()
                )
            })?;
            let r = self::ready(&w, unix_ns()).map_err(anyhow::Error::msg)?;
            *ready.lock().unwrap_or_else(|p| p.into_inner()) = Some(r);
        } else if let Ok(replies) = session
            .get(keys::weights_latest(&cfg.run))
            .timeout(Duration::from_secs(2))
            .wait()
        {
            // A late joiner takes the learner's cached newest weights.
            while let Ok(r) = replies.recv() {
                if let Ok(s) = r.result() {
                    let _ = tx.try_send(s.payload().clone());
                }
            }
        }
        Ok(Self {
            ready,
            retire,
            done,
            validator,
            _sub: sub,
        })
    }

    /// Swaps validated weights in, if any are ready (never waits for the validator): the
    /// latency from publication in µs when it did.
    pub(crate) fn swap_into(&self, controller: &mut Controller, shared: &Shared) -> Option<f64> {
        let swap_started = Instant::now();
        let r = self.ready.try_lock().ok()?.take()?;
        let latency_us = unix_ns().saturating_sub(r.published_unix_ns) as f64 / 1e3;
        let v = r.actor.policy_version;
        if let Some(old) = controller.swap_in(r.actor) {
            let _ = self.retire.send(old);
        }
        let in_loop_us = swap_started.elapsed().as_secs_f64() * 1e6;
        let mut rep = shared.report.lock().unwrap_or_else(|p| p.into_inner());
        rep.policy_version = Some(v);
        rep.weights_swapped += 1;
        rep.swap_in_loop_max_us = rep.swap_in_loop_max_us.max(in_loop_us);
        Some(latency_us)
    }

    pub(crate) fn stop(self) {
        self.done.store(true, Ordering::Relaxed);
        let _ = self.validator.join();
    }
}

fn zenoh_error(e: zenoh::Error) -> anyhow::Error {
    anyhow::anyhow!("zenoh: {e}")
}
