//! `starling._starling`: the native half of the `starling` Python package.
//!
//! It wraps [`flock::env::Env`] three ways: [`PyEnv`] (one swarm, under the PettingZoo
//! `ParallelEnv` of `starling/parallel.py`), [`PyVecEnv`] (many swarms stepped in one
//! call, with the GIL released and rayon across the swarms, observations written
//! straight into numpy arrays) and [`PyBaseline`] (a rule-based controller acting on
//! a `PyEnv` from Python). Episode `k` of root seed `S` is `trainer eval --seed S`'s
//! episode `k`, bit for bit.

use std::sync::Mutex;

use flock::controllers::{self, Action, Controller};
use flock::env::Status;
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray3, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use rayon::prelude::*;

mod render;
mod swarm;

use swarm::{status_code, Frame, Swarm};

fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// Parses the overrides (a JSON object from Python) into a TOML table.
fn overrides_of(json: Option<&str>) -> PyResult<Option<toml::Table>> {
    let Some(json) = json else { return Ok(None) };
    let value: serde_json::Value =
        serde_json::from_str(json).map_err(|e| value_error(format!("overrides: {e}")))?;
    if value.as_object().is_some_and(|o| o.is_empty()) {
        return Ok(None);
    }
    serde_json::from_value::<toml::Table>(value)
        .map(Some)
        .map_err(|e| {
            value_error(format!(
                "overrides: {e} (values must be numbers, strings, booleans, lists or tables)"
            ))
        })
}

/// The actions of `n` drones from a numpy array of shape `shape` (copied; any float
/// dtype numpy can cast to float64 was cast by the caller).
fn actions_of(a: &PyReadonlyArrayDyn<'_, f64>, shape: &[usize], what: &str) -> PyResult<Vec<f64>> {
    if a.shape() != shape {
        return Err(value_error(format!(
            "{what}: actions of shape {:?}, expected {shape:?}",
            a.shape()
        )));
    }
    Ok(match a.as_slice() {
        Ok(s) => s.to_vec(),
        Err(_) => a.as_array().iter().copied().collect(),
    })
}

/// One swarm episode (the core of `starling.parallel_env`).
#[pyclass(name = "Env", module = "starling._starling")]
struct PyEnv {
    swarm: Swarm,
    /// Episodes started so far under the current root seed (the next one's index).
    next_episode: u64,
    /// Status before the last step (to tell which drones ended in it).
    before: Vec<Status>,
}

#[pymethods]
impl PyEnv {
    #[new]
    #[pyo3(signature = (scenario, agents=None, overrides=None, action_frame="heading", seed=0))]
    fn new(
        scenario: &str,
        agents: Option<usize>,
        overrides: Option<&str>,
        action_frame: &str,
        seed: u64,
    ) -> PyResult<Self> {
        let frame = Frame::parse(action_frame).map_err(value_error)?;
        let s = swarm::resolve(scenario, agents, overrides_of(overrides)?).map_err(value_error)?;
        let swarm = Swarm::new(std::sync::Arc::new(s), frame, seed, 0);
        let before = swarm.env.status().to_vec();
        Ok(Self {
            swarm,
            next_episode: 1,
            before,
        })
    }

    /// Starts the next episode; with `seed`, episode 0 of that root seed.
    #[pyo3(signature = (seed=None))]
    fn reset(&mut self, seed: Option<u64>) {
        let root = seed.unwrap_or(self.swarm.root_seed);
        if seed.is_some() {
            self.next_episode = 0;
        }
        self.swarm.restart(root, self.next_episode);
        self.next_episode += 1;
        self.before = self.swarm.env.status().to_vec();
    }

    /// Steps one control tick with `actions` (agents × 3 in the action frame; rows of
    /// drones that no longer fly are ignored).
    fn step(&mut self, py: Python<'_>, actions: PyReadonlyArrayDyn<'_, f64>) -> PyResult<()> {
        if self.swarm.env.done() {
            return Err(value_error("step: the episode is over; call reset()"));
        }
        let a = actions_of(&actions, &[self.swarm.agents(), 3], "step")?;
        self.before = self.swarm.env.status().to_vec();
        let swarm = &mut self.swarm;
        py.detach(|| swarm.step(&a));
        Ok(())
    }

    /// Every drone's flat observation (agents × obs_dim, float32; zeros for drones
    /// that no longer fly).
    fn observations<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f32>> {
        let (n, d) = (self.swarm.agents(), self.swarm.layout.len());
        let mut out = vec![0.0f32; n * d];
        self.swarm.write_observations(&mut out);
        Array2::from_shape_vec((n, d), out)
            .expect("n × d values")
            .into_pyarray(py)
    }

    /// Each drone's reward of the last tick (the sum of its weighted terms; 0 for a
    /// drone that did not fly in it).
    fn rewards<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        let r: Vec<f64> = self
            .before
            .iter()
            .enumerate()
            .map(|(i, s)| {
                if *s == Status::Flying {
                    self.swarm.reward(i)
                } else {
                    0.0
                }
            })
            .collect();
        r.into_pyarray(py)
    }

    /// The velocity setpoints (ENU, m/s; agents × 3) the model flew at the last
    /// step: the actions after the scenario's safety filter (the same as the actions
    /// when the scenario has none).
    fn flown_setpoints<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let v: Vec<f64> = self
            .swarm
            .flown()
            .iter()
            .flat_map(|a| [a.velocity_enu.x, a.velocity_enu.y, a.velocity_enu.z])
            .collect();
        Array2::from_shape_vec((self.swarm.agents(), 3), v)
            .expect("n × 3 values")
            .into_pyarray(py)
    }

    /// Each drone's weighted reward terms of the last tick (agents × 7, in the order
    /// of `reward_names`).
    fn reward_terms<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let n = self.swarm.agents();
        let mut v = Vec::with_capacity(n * 7);
        for (i, s) in self.before.iter().enumerate() {
            if *s == Status::Flying {
                v.extend_from_slice(&self.swarm.reward_terms(i));
            } else {
                v.extend_from_slice(&[0.0; 7]);
            }
        }
        Array2::from_shape_vec((n, 7), v)
            .expect("n × 7 values")
            .into_pyarray(py)
    }

    /// Each drone's status: 0 flying, 1 arrived, 2 collided, 3 landed.
    fn status<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<u8>> {
        let s: Vec<u8> = self
            .swarm
            .env
            .status()
            .iter()
            .map(|s| status_code(*s))
            .collect();
        s.into_pyarray(py)
    }

    /// Each drone's status before the last step (same codes as `status`).
    fn status_before<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<u8>> {
        let s: Vec<u8> = self.before.iter().map(|s| status_code(*s)).collect();
        s.into_pyarray(py)
    }

    /// True positions (agents × 3, world ENU, m).
    fn positions<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let v: Vec<f64> = self
            .swarm
            .env
            .states()
            .iter()
            .flat_map(|s| s.position_enu.iter().copied().collect::<Vec<_>>())
            .collect();
        Array2::from_shape_vec((self.swarm.agents(), 3), v)
            .expect("n × 3 values")
            .into_pyarray(py)
    }

    /// True velocities (agents × 3, world ENU, m/s).
    fn velocities<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let v: Vec<f64> = self
            .swarm
            .env
            .states()
            .iter()
            .flat_map(|s| s.velocity_enu.iter().copied().collect::<Vec<_>>())
            .collect();
        Array2::from_shape_vec((self.swarm.agents(), 3), v)
            .expect("n × 3 values")
            .into_pyarray(py)
    }

    /// Whether the episode is over (every drone arrived or collided, or the time ran out).
    fn done(&self) -> bool {
        self.swarm.env.done()
    }

    /// The episode's metrics so far, as JSON (the fields of `trainer eval --json`'s
    /// episodes).
    fn metrics_json(&self) -> String {
        serde_json::to_string(&self.swarm.env.metrics()).unwrap_or_default()
    }

    /// The episode's events so far, as JSON (tick, agent, kind, position).
    fn events_json(&self) -> String {
        let ev: Vec<serde_json::Value> = self
            .swarm
            .env
            .events()
            .iter()
            .map(|e| {
                serde_json::json!({
                    "tick": e.tick,
                    "agent": e.agent,
                    "event": e.kind.name(),
                    "other": e.kind.other(),
                    "position_enu_m": e.position_enu,
                })
            })
            .collect();
        serde_json::Value::Array(ev).to_string()
    }

    /// The top view now (height × width × 3, uint8).
    #[pyo3(signature = (width=640, height=480))]
    fn render<'py>(
        &self,
        py: Python<'py>,
        width: usize,
        height: usize,
    ) -> PyResult<Bound<'py, PyArray3<u8>>> {
        if !(16..=8192).contains(&width) || !(16..=8192).contains(&height) {
            return Err(value_error(format!(
                "render: {width} × {height} pixels; each side must be 16..=8192"
            )));
        }
        let img = render::top_view(&self.swarm.env, width, height);
        Ok(Array3::from_shape_vec((height, width, 3), img)
            .expect("h × w × 3 bytes")
            .into_pyarray(py))
    }

    /// Lower and upper bound of every observation entry (float32, ±inf where the model
    /// guarantees none).
    fn observation_bounds<'py>(
        &self,
        py: Python<'py>,
    ) -> (Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<f32>>) {
        let (lo, hi) = swarm::observation_bounds(&self.swarm.layout);
        (
            Array1::from(lo).into_pyarray(py),
            Array1::from(hi).into_pyarray(py),
        )
    }

    #[getter]
    fn agents(&self) -> usize {
        self.swarm.agents()
    }
    #[getter]
    fn obs_dim(&self) -> usize {
        self.swarm.layout.len()
    }
    #[getter]
    fn obs_layout_version(&self) -> u32 {
        self.swarm.layout.version
    }
    #[getter]
    fn v_max_m_s(&self) -> f64 {
        self.swarm.scenario.config.v_max_m_s
    }
    #[getter]
    fn action_frame(&self) -> &'static str {
        match self.swarm.frame {
            Frame::Heading => "heading",
            Frame::Enu => "enu",
        }
    }
    #[getter]
    fn root_seed(&self) -> u64 {
        self.swarm.root_seed
    }
    #[getter]
    fn episode(&self) -> u64 {
        self.swarm.episode
    }
    #[getter]
    fn episode_seed(&self) -> u64 {
        self.swarm.env.seed()
    }
    #[getter]
    fn tick(&self) -> u64 {
        self.swarm.env.tick()
    }
    #[getter]
    fn max_ticks(&self) -> u64 {
        self.swarm.scenario.max_ticks()
    }
    #[getter]
    fn control_dt_s(&self) -> f64 {
        self.swarm.scenario.control_dt_s()
    }
    #[getter]
    fn scenario_name(&self) -> String {
        self.swarm.scenario.config.name.clone()
    }
    /// The scenario as flown (overrides applied), as TOML.
    #[getter]
    fn scenario_toml(&self) -> String {
        self.swarm.scenario.to_toml().0
    }
    /// The neighbour slots K and rays R of the observation.
    #[getter]
    fn max_neighbours(&self) -> usize {
        self.swarm.layout.max_neighbours
    }
    #[getter]
    fn rays(&self) -> usize {
        self.swarm.layout.rays
    }
}

/// A rule-based baseline acting on an `Env` (rebuilt at the start of each episode, as
/// `trainer eval` builds one per episode).
#[pyclass(name = "Baseline", module = "starling._starling")]
struct PyBaseline {
    name: String,
    state: Mutex<Option<BaselineState>>,
}

struct BaselineState {
    key: (u64, u64),
    controller: Box<dyn Controller>,
    actions: Vec<Action>,
}

#[pymethods]
impl PyBaseline {
    #[new]
    fn new(name: &str) -> PyResult<Self> {
        if !controllers::NAMES.contains(&name) {
            return Err(value_error(format!(
                "unknown baseline `{name}`: one of {}",
                controllers::NAMES.join(", ")
            )));
        }
        Ok(Self {
            name: name.to_owned(),
            state: Mutex::new(None),
        })
    }

    /// The baseline's actions for every drone of `env` now, in `env`'s action frame
    /// (agents × 3, float64): its own setpoints, before the scenario's safety filter,
    /// which `env.step` applies to every action. Stepped in the "enu" frame, the env
    /// then flies exactly what `trainer eval` flies.
    fn act<'py>(&self, py: Python<'py>, env: &PyEnv) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let sw = &env.swarm;
        let key = (sw.root_seed, sw.episode);
        let mut guard = self.state.lock().unwrap_or_else(|e| e.into_inner());
        let fresh = guard
            .as_ref()
            .is_none_or(|s| s.key != key || sw.env.tick() == 0);
        if fresh {
            // Unfiltered: the env passes every action through the scenario's filter.
            let controller =
                controllers::unfiltered_by_name(&self.name, &sw.scenario).map_err(value_error)?;
            *guard = Some(BaselineState {
                key,
                controller,
                actions: vec![Action::default(); sw.agents()],
            });
        }
        let st = guard.as_mut().expect("set above");
        st.controller.act(sw.env.observations(), &mut st.actions);
        let v_max = sw.scenario.config.v_max_m_s;
        let mut out = Vec::with_capacity(3 * sw.agents());
        for (a, o) in st.actions.iter().zip(sw.env.observations()) {
            let v = a.velocity_enu;
            match sw.frame {
                Frame::Enu => out.extend_from_slice(&[v.x, v.y, v.z]),
                Frame::Heading => {
                    let (c, s) = (o.yaw_rad.cos(), o.yaw_rad.sin());
                    out.extend_from_slice(&[
                        (c * v.x + s * v.y) / v_max,
                        (-s * v.x + c * v.y) / v_max,
                        v.z / v_max,
                    ]);
                }
            }
        }
        Ok(Array2::from_shape_vec((sw.agents(), 3), out)
            .expect("n × 3 values")
            .into_pyarray(py))
    }

    #[getter]
    fn name(&self) -> &str {
        &self.name
    }
}

/// One swarm of a `VecEnv`.
struct Slot {
    swarm: Swarm,
    /// The episode ended at the last step: the next step starts a new one.
    ended: bool,
    /// Episode to start at the next step (assigned in slot order before stepping).
    next: Option<u64>,
}

/// The outputs of one vector step, one contiguous buffer each.
struct StepOut {
    obs: Vec<f32>,
    rewards: Vec<f64>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    active: Vec<bool>,
    reset: Vec<bool>,
    /// Drone-steps flown in this step (drones flying before it).
    agent_steps: u64,
    /// (slot, episode index, episode seed, metrics JSON) of the episodes that ended.
    finished: Vec<(usize, u64, u64, String)>,
}

/// An ended episode of a slot: (episode index, episode seed, metrics JSON).
type Ended = (u64, u64, String);

struct VecCore {
    slots: Vec<Slot>,
    root_seed: u64,
    next_episode: u64,
    agents: usize,
    obs_dim: usize,
}

impl VecCore {
    fn reset(&mut self, root: u64) -> StepOut {
        self.root_seed = root;
        self.next_episode = 0;
        for s in &mut self.slots {
            s.ended = true;
        }
        self.step(&[])
    }

    /// Steps every swarm; a swarm whose episode ended at the previous step starts
    /// its next episode instead (its actions are ignored, its rewards are zero).
    /// `actions` is empty only from `reset` (every swarm restarts).
    fn step(&mut self, actions: &[f64]) -> StepOut {
        let (e, n, d) = (self.slots.len(), self.agents, self.obs_dim);
        for s in &mut self.slots {
            if s.ended {
                s.next = Some(self.next_episode);
                self.next_episode += 1;
            }
        }
        let mut out = StepOut {
            obs: vec![0.0; e * n * d],
            rewards: vec![0.0; e * n],
            terminated: vec![false; e * n],
            truncated: vec![false; e * n],
            active: vec![false; e * n],
            reset: vec![false; e],
            agent_steps: 0,
            finished: Vec::new(),
        };
        let root = self.root_seed;
        let per_slot: Vec<(u64, Option<Ended>)> = self
            .slots
            .par_iter_mut()
            .zip(out.obs.par_chunks_mut(n * d))
            .zip(out.rewards.par_chunks_mut(n))
            .zip(out.terminated.par_chunks_mut(n))
            .zip(out.truncated.par_chunks_mut(n))
            .zip(out.active.par_chunks_mut(n))
            .zip(out.reset.par_iter_mut())
            .enumerate()
            .map(
                |(k, ((((((slot, obs), rew), term), trunc), active), reset))| {
                    let mut flown = 0;
                    let mut ended = None;
                    if let Some(ep) = slot.next.take() {
                        slot.swarm.restart(root, ep);
                        slot.ended = false;
                        *reset = true;
                    } else {
                        let before: Vec<bool> = slot
                            .swarm
                            .env
                            .status()
                            .iter()
                            .map(|s| *s == Status::Flying)
                            .collect();
                        slot.swarm.step(&actions[k * n * 3..(k + 1) * n * 3]);
                        let done = slot.swarm.env.done();
                        for (i, (&was, st)) in
                            before.iter().zip(slot.swarm.env.status()).enumerate()
                        {
                            if !was {
                                continue;
                            }
                            flown += 1;
                            rew[i] = slot.swarm.reward(i);
                            if *st != Status::Flying {
                                term[i] = true;
                            } else if done {
                                trunc[i] = true;
                            }
                        }
                        if done {
                            slot.ended = true;
                            let m = serde_json::to_string(&slot.swarm.env.metrics())
                                .unwrap_or_default();
                            ended = Some((slot.swarm.episode, slot.swarm.env.seed(), m));
                        }
                    }
                    // Acts at the next step: flies, and its episode goes on.
                    for (a, st) in active.iter_mut().zip(slot.swarm.env.status()) {
                        *a = *st == Status::Flying && !slot.ended;
                    }
                    slot.swarm.write_observations(obs);
                    (flown, ended)
                },
            )
            .collect();
        for (k, (flown, ended)) in per_slot.into_iter().enumerate() {
            out.agent_steps += flown;
            if let Some((ep, seed, m)) = ended {
                out.finished.push((k, ep, seed, m));
            }
        }
        out
    }
}

type StepArrays<'py> = (
    Bound<'py, PyArray3<f32>>,
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray2<bool>>,
    Bound<'py, PyArray2<bool>>,
    Bound<'py, PyArray2<bool>>,
    Bound<'py, PyArray1<bool>>,
    Vec<(usize, u64, u64, String)>,
);

fn arrays<'py>(py: Python<'py>, o: StepOut, e: usize, n: usize, d: usize) -> StepArrays<'py> {
    let shaped2 = |v: Vec<bool>| Array2::from_shape_vec((e, n), v).expect("e × n");
    (
        Array3::from_shape_vec((e, n, d), o.obs)
            .expect("e × n × d")
            .into_pyarray(py),
        Array2::from_shape_vec((e, n), o.rewards)
            .expect("e × n")
            .into_pyarray(py),
        shaped2(o.terminated).into_pyarray(py),
        shaped2(o.truncated).into_pyarray(py),
        shaped2(o.active).into_pyarray(py),
        Array1::from(o.reset).into_pyarray(py),
        o.finished,
    )
}

/// Many swarms of one scenario, stepped together (the core of `starling.VecEnv`).
#[pyclass(name = "VecEnv", module = "starling._starling")]
struct PyVecEnv {
    core: VecCore,
    template: PyEnv,
}

#[pymethods]
impl PyVecEnv {
    #[new]
    #[pyo3(signature = (scenario, num_envs, agents=None, overrides=None, action_frame="heading", seed=0))]
    fn new(
        scenario: &str,
        num_envs: usize,
        agents: Option<usize>,
        overrides: Option<&str>,
        action_frame: &str,
        seed: u64,
    ) -> PyResult<Self> {
        if num_envs == 0 || num_envs > 65_536 {
            return Err(value_error(format!(
                "num_envs={num_envs}: must be 1..=65536"
            )));
        }
        let template = PyEnv::new(scenario, agents, overrides, action_frame, seed)?;
        let slots = (0..num_envs)
            .map(|k| Slot {
                swarm: Swarm::new(
                    template.swarm.scenario.clone(),
                    template.swarm.frame,
                    seed,
                    k as u64,
                ),
                ended: true,
                next: None,
            })
            .collect();
        let core = VecCore {
            slots,
            root_seed: seed,
            next_episode: 0,
            agents: template.swarm.agents(),
            obs_dim: template.swarm.layout.len(),
        };
        Ok(Self { core, template })
    }

    /// Starts episodes 0..num_envs of root seed `seed` (the current root seed if
    /// None). Returns the step arrays (observations etc.; rewards zero).
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: Option<u64>) -> StepArrays<'py> {
        let root = seed.unwrap_or(self.core.root_seed);
        let core = &mut self.core;
        let o = py.detach(|| core.reset(root));
        let (e, n, d) = (core.slots.len(), core.agents, core.obs_dim);
        arrays(py, o, e, n, d)
    }

    /// Steps every swarm with `actions` (num_envs × agents × 3, float64).
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArrayDyn<'_, f64>,
    ) -> PyResult<StepArrays<'py>> {
        let (e, n, d) = (self.core.slots.len(), self.core.agents, self.core.obs_dim);
        let a = actions_of(&actions, &[e, n, 3], "VecEnv.step")?;
        let core = &mut self.core;
        let o = py.detach(|| core.step(&a));
        Ok(arrays(py, o, e, n, d))
    }

    /// Runs `steps` vector steps entirely in Rust, each drone flying 0.6 × its
    /// observed goal direction in the heading frame (what `starling.bench` does from
    /// Python): the Rust throughput of this vector environment. Returns (agent
    /// steps, seconds).
    fn bench_native(&mut self, py: Python<'_>, steps: usize) -> PyResult<(u64, f64)> {
        if self.template.swarm.frame != Frame::Heading {
            return Err(value_error("bench_native: needs action_frame=\"heading\""));
        }
        let (e, n, d) = (self.core.slots.len(), self.core.agents, self.core.obs_dim);
        let goal = d - flock::obs::ObsLayout::GOAL;
        let core = &mut self.core;
        Ok(py.detach(|| {
            let mut o = core.reset(core.root_seed);
            let mut actions = vec![0.0; e * n * 3];
            let t0 = std::time::Instant::now();
            let mut agent_steps = 0;
            for _ in 0..steps {
                for (a, ob) in actions.chunks_exact_mut(3).zip(o.obs.chunks_exact(d)) {
                    for j in 0..3 {
                        a[j] = 0.6 * f64::from(ob[goal + j]);
                    }
                }
                o = core.step(&actions);
                agent_steps += o.agent_steps;
            }
            (agent_steps, t0.elapsed().as_secs_f64())
        }))
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.core.slots.len()
    }
    #[getter]
    fn root_seed(&self) -> u64 {
        self.core.root_seed
    }
    /// A one-swarm `Env` of the same scenario (spaces, bounds, names).
    #[getter]
    fn template(slf: PyRef<'_, Self>) -> PyResult<Py<PyEnv>> {
        let t = &slf.template;
        let env = PyEnv {
            swarm: t.swarm.clone(),
            next_episode: t.next_episode,
            before: t.before.clone(),
        };
        Py::new(slf.py(), env)
    }
}

/// The names of the scenarios built into the package.
#[pyfunction]
fn scenario_names() -> Vec<&'static str> {
    swarm::scenario_names()
}

/// The names of the rule-based baselines.
#[pyfunction]
fn baseline_names() -> Vec<&'static str> {
    controllers::NAMES.to_vec()
}

/// The names of the reward terms, in the order of `Env.reward_terms()`.
#[pyfunction]
fn reward_names() -> Vec<&'static str> {
    flock::reward::RewardTerms::NAMES.to_vec()
}

/// Threads rayon steps a `VecEnv` with (`RAYON_NUM_THREADS`, else the cores).
#[pyfunction]
fn num_threads() -> usize {
    rayon::current_num_threads()
}

#[pymodule]
fn _starling(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyEnv>()?;
    m.add_class::<PyVecEnv>()?;
    m.add_class::<PyBaseline>()?;
    m.add_function(wrap_pyfunction!(scenario_names, m)?)?;
    m.add_function(wrap_pyfunction!(baseline_names, m)?)?;
    m.add_function(wrap_pyfunction!(reward_names, m)?)?;
    m.add_function(wrap_pyfunction!(num_threads, m)?)?;
    m.add("OBS_LAYOUT_VERSION", flock::obs::OBS_LAYOUT_VERSION)?;
    Ok(())
}
