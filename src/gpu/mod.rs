//! The GPU backend (feature `gpu`): the fluid step on an OpenCL device, as one more
//! [`FluidSolver`] (docs/gpu.md).
//!
//! **What runs where.** The populations live on the device and never come back during a run
//! but at output, checkpoint and diagnostic times. Each step the device runs one kernel
//! (`lb.cl`: D3Q19 BGK with Guo forcing, in place in the AA pattern or on two lattices, the
//! CPU's collision operation for operation). The spreading's sums and the interpolation run
//! on the device too (`DeviceSpread`): the host sends the stencil records of its fused
//! spreading up (80 B per node with the two-point kernel), the device gathers each forced
//! row from them and interpolates the nodes' velocities from them, and those come back
//! (24 B per node), all in the CPU's order of sums. Membrane forces, contact and the node
//! move stay on the host. Without records (a distributed run) the force rows the host wrote
//! are uploaded and the velocity of those rows is read back, each packed into one transfer.
//! A fluid-only run (Couette, Poiseuille with its uniform body force) moves nothing but the
//! wall exchange, and that only when an output asks for the wall stress.
//!
//! **Why OpenCL.** One kernel source runs on NVIDIA, AMD and Intel GPUs and, through PoCL, on
//! the CPU, so the backend is tested where no GPU is (CI installs `pocl-opencl-icd`); the
//! devices that matter offer f64 (`cl_khr_fp64`), which WGSL does not. The library is loaded
//! at run time (`opencl3`'s dynamic loading), so a build with the feature still starts on a
//! machine without OpenCL and says so when a GPU run is asked for.
//!
//! **Numbers.** In f64 the kernel gives the CPU's populations to round-off (the tests in
//! `tests/gpu.rs` measure it); a device's state is written in the CPU's checkpoint layout, so
//! a checkpoint taken on either device resumes on the other.

use crate::fluid::{FieldStats, Fluid, ForceField, Storage, Streaming, WallExchange, ZBoundary};
use crate::ibm::{self, Grid, KernelKind};
use crate::lattice::{CF, Q, W};
use crate::solver::FluidSolver;
use opencl3::command_queue::CommandQueue;
use opencl3::context::Context;
use opencl3::device::{Device, CL_DEVICE_TYPE_ALL, CL_DEVICE_TYPE_GPU};
use opencl3::kernel::{ExecuteKernel, Kernel};
use opencl3::memory::{Buffer, CL_MEM_READ_ONLY, CL_MEM_READ_WRITE};
use opencl3::program::Program;
use opencl3::types::{cl_double, cl_int, cl_uint, CL_BLOCKING};
use std::sync::{Arc, Mutex};

/// The kernels' source.
const SOURCE: &str = include_str!("lb.cl");

/// An OpenCL device with its context and in-order queue.
pub struct GpuDevice {
    context: Context,
    queue: CommandQueue,
    name: String,
}

impl GpuDevice {
    /// The device a run uses: `CAPSFLOW_OPENCL_DEVICE=N` picks the N-th device of all
    /// platforms (as `clinfo -l` lists them); otherwise the first GPU, or else the first
    /// device of any kind (PoCL's CPU device where no GPU is).
    pub fn open() -> Result<Arc<GpuDevice>, String> {
        // The ICD loader's first listing of the platforms is not safe to race (seen with
        // ocl-icd and PoCL when tests open devices from several threads at once).
        static OPENING: Mutex<()> = Mutex::new(());
        let _one_at_a_time = OPENING.lock().unwrap_or_else(|e| e.into_inner());
        let none = |e: opencl3::error_codes::ClError| {
            format!(
                "no OpenCL device could be listed ({e}): domain.device = \"gpu\" needs an \
                 OpenCL driver (an NVIDIA, AMD or Intel GPU driver, or pocl-opencl-icd for \
                 the CPU)"
            )
        };
        let all = opencl3::device::get_all_devices(CL_DEVICE_TYPE_ALL).map_err(none)?;
        let id = match std::env::var("CAPSFLOW_OPENCL_DEVICE") {
            Ok(s) => {
                let n: usize = s.trim().parse().map_err(|_| {
                    format!("CAPSFLOW_OPENCL_DEVICE must be a device number, got `{s}`")
                })?;
                *all.get(n).ok_or_else(|| {
                    format!(
                        "CAPSFLOW_OPENCL_DEVICE = {n}, but there are {} OpenCL devices (0 to {})",
                        all.len(),
                        all.len().saturating_sub(1)
                    )
                })?
            }
            Err(_) => {
                let gpus = opencl3::device::get_all_devices(CL_DEVICE_TYPE_GPU).unwrap_or_default();
                *gpus.first().or(all.first()).ok_or_else(|| {
                    "no OpenCL device found: domain.device = \"gpu\" needs an OpenCL driver \
                     (a GPU driver, or pocl-opencl-icd for the CPU)"
                        .to_string()
                })?
            }
        };
        let device = Device::new(id);
        let name = device
            .name()
            .map_err(|e| format!("OpenCL device name: {e}"))?;
        let ext = device.extensions().unwrap_or_default();
        if !ext.contains("cl_khr_fp64") {
            return Err(format!(
                "the OpenCL device `{name}` has no double precision (cl_khr_fp64); the GPU \
                 backend keeps its force and velocity fields in f64"
            ));
        }
        let context = Context::from_device(&device)
            .map_err(|e| format!("OpenCL context on `{name}`: {e}"))?;
        let queue = CommandQueue::create_default(&context, 0)
            .map_err(|e| format!("OpenCL queue on `{name}`: {e}"))?;
        Ok(Arc::new(GpuDevice {
            context,
            queue,
            name,
        }))
    }

    /// The device's name, as its driver gives it.
    pub fn name(&self) -> &str {
        &self.name
    }

    fn program(&self, options: &str) -> Result<Program, String> {
        Program::create_and_build_from_source(&self.context, SOURCE, options)
            .map_err(|log| format!("building the OpenCL kernels for `{}`: {log}", self.name))
    }

    fn buffer<T>(&self, n: usize, read_only: bool) -> Result<Buffer<T>, String> {
        let flags = if read_only {
            CL_MEM_READ_ONLY
        } else {
            CL_MEM_READ_WRITE
        };
        // SAFETY: no host pointer; the buffer is written before it is read.
        unsafe { Buffer::<T>::create(&self.context, flags, n.max(1), std::ptr::null_mut()) }
            .map_err(|e| {
                format!(
                    "allocating {} MB on `{}`: {e}",
                    (n * std::mem::size_of::<T>()) >> 20,
                    self.name
                )
            })
    }

    /// The device's memory bandwidth in GB/s, measured by a copy kernel over `mb` MB (read
    /// once, written once: 2·mb MB moved per pass), the best of `passes`.
    pub fn copy_bandwidth(&self, mb: usize, passes: usize) -> Result<f64, String> {
        let n = (mb << 20) / 8;
        let program = self.program("")?;
        let kernel = Kernel::create(&program, "copy").map_err(|e| e.to_string())?;
        let mut a = self.buffer::<f64>(n, false)?;
        let b = self.buffer::<f64>(n, false)?;
        self.write(&mut a, 0, &vec![1.0f64; n])?;
        let mut best = f64::INFINITY;
        for _ in 0..passes.max(2) {
            let t = std::time::Instant::now();
            // SAFETY: both buffers hold n doubles, the global size.
            unsafe {
                ExecuteKernel::new(&kernel)
                    .set_arg(&a)
                    .set_arg(&b)
                    .set_global_work_size(n)
                    .enqueue_nd_range(&self.queue)
            }
            .map_err(|e| e.to_string())?;
            self.queue.finish().map_err(|e| e.to_string())?;
            best = best.min(t.elapsed().as_secs_f64());
        }
        Ok(2.0 * (n * 8) as f64 / best / 1e9)
    }

    fn write<T>(&self, buf: &mut Buffer<T>, offset: usize, data: &[T]) -> Result<(), String> {
        if data.is_empty() {
            return Ok(());
        }
        // SAFETY: blocking write of `data` within the buffer (callers keep offsets in range).
        unsafe {
            self.queue.enqueue_write_buffer(
                buf,
                CL_BLOCKING,
                offset * std::mem::size_of::<T>(),
                data,
                &[],
            )
        }
        .map(|_| ())
        .map_err(|e| format!("writing to `{}`: {e}", self.name))
    }

    fn read<T>(&self, buf: &Buffer<T>, offset: usize, data: &mut [T]) -> Result<(), String> {
        if data.is_empty() {
            return Ok(());
        }
        // SAFETY: blocking read into `data` from within the buffer.
        unsafe {
            self.queue.enqueue_read_buffer(
                buf,
                CL_BLOCKING,
                offset * std::mem::size_of::<T>(),
                data,
                &[],
            )
        }
        .map(|_| ())
        .map_err(|e| format!("reading from `{}`: {e}", self.name))
    }
}

/// The storage types the kernels are built for.
pub trait GpuStorage: Storage + Default + Send + Sync + 'static {
    /// The build options that select this storage in `lb.cl`.
    const OPTIONS: &'static str;
}
impl GpuStorage for f64 {
    const OPTIONS: &'static str = "";
}
impl GpuStorage for f32 {
    const OPTIONS: &'static str = "-DSTORE_F32";
}

/// The fluid on an OpenCL device (see the module's documentation).
pub struct GpuFluid<S: GpuStorage> {
    dev: Arc<GpuDevice>,
    kernel: Mutex<Kernel>,
    f: Buffer<S>,
    /// The second lattice (two lattices only; a placeholder for the AA pattern).
    g: Buffer<S>,
    streaming: Streaming,
    /// AA only: the populations are in the swapped layout (after an odd AA step).
    swapped: bool,
    /// The force of the forced rows, packed in slot order ([`Self::slots`]).
    force_buf: Buffer<f64>,
    /// Per row y + ny z: its slot in the packed force and velocity, −1 where no force acts.
    slot_buf: Buffer<i32>,
    /// The step velocity of the forced rows, packed as the force.
    vel_buf: Buffer<f64>,
    wall_buf: Buffer<f64>,
    size: [usize; 3],
    tau: f64,
    /// The collision's rates ([`crate::lattice::Rates`]), the CPU's arithmetic either way.
    rates: crate::lattice::Rates,
    boundary: ZBoundary,
    steps: u64,
    force: ForceField,
    /// `Some(u)`: the device's force field is exactly the uniform part `u` (or none) with no
    /// row of the immersed boundary, so an unchanged field needs no upload.
    uploaded_uniform: Option<Option<[f64; 3]>>,
    /// The velocity of the last step in the forced rows, read back for the interpolation
    /// (empty unless kept, [`FluidSolver::keep_step_velocity`]).
    step_u: Vec<[f64; 3]>,
    /// The forced rows of the last upload, in slot order, and each row's slot (−1: none) as
    /// the device holds it.
    slots: Vec<usize>,
    row_slot: Vec<i32>,
    /// Host staging of the packed rows (force up, velocity down).
    staging: Vec<f64>,
    /// A host copy of the populations for the observables, with the step it was taken at.
    mirror: Mutex<Option<(u64, Fluid<S>)>>,
    /// The immersed boundary's spreading and interpolation on the device ([`DeviceSpread`]).
    ib: DeviceSpread,
}

/// The immersed boundary's spreading and interpolation on the device: the host's stencil
/// records ([`crate::fluid::SpreadRecords`], 3 W + 4 values per node) go up once per step,
/// the forced rows are gathered from them on the device (`spread_gather`), and the nodes'
/// velocities are interpolated there from the same records (`interpolate_records`) and come
/// back, 24 B per node. The force rows and the step velocity stay on the device.
struct DeviceSpread {
    gather: Mutex<Kernel>,
    interpolate: Mutex<Kernel>,
    /// The records and their capacity in values.
    rec: Buffer<f64>,
    rec_cap: usize,
    /// The bucket offsets (rows + 1 entries), and their host staging.
    start: Buffer<u32>,
    start_staging: Vec<u32>,
    /// The row of each slot (the inverse of `slot_buf`, written with it).
    rows: Buffer<i32>,
    /// The interpolated velocities, per record, and their capacity in values.
    out: Buffer<f64>,
    out_cap: usize,
    /// The node of each record of the last gathered step, and that step's kernel width
    /// (`None` after any other step: then there is nothing to interpolate on the device).
    order: Vec<u32>,
    width: Option<usize>,
    /// The host force field's [`ForceField::generation`] when the device gathered the rows:
    /// while it is unchanged the host's active cells are stale and the device holds them.
    gathered_at: Option<u64>,
    /// Steps whose forced rows were gathered on the device.
    steps: u64,
}

/// A fluid on the GPU with storage `S`, as a [`FluidSolver`].
pub fn new_fluid<S: GpuStorage>(
    size: [usize; 3],
    tau: f64,
    boundary: ZBoundary,
    streaming: Streaming,
) -> Result<Box<dyn FluidSolver>, String> {
    Ok(Box::new(GpuFluid::<S>::with_streaming(
        GpuDevice::open()?,
        size,
        tau,
        boundary,
        streaming,
    )?))
}

impl<S: GpuStorage> GpuFluid<S> {
    /// A fluid in the AA pattern (in place, one lattice: the CPU's default).
    pub fn new(
        dev: Arc<GpuDevice>,
        size: [usize; 3],
        tau: f64,
        boundary: ZBoundary,
    ) -> Result<Self, String> {
        Self::with_streaming(dev, size, tau, boundary, Streaming::Aa)
    }

    /// A fluid with the given streaming pattern: the same numbers either way, bit for bit.
    pub fn with_streaming(
        dev: Arc<GpuDevice>,
        size: [usize; 3],
        tau: f64,
        boundary: ZBoundary,
        streaming: Streaming,
    ) -> Result<Self, String> {
        let [nx, ny, nz] = size;
        let cells = nx * ny * nz;
        let program = dev.program(S::OPTIONS)?;
        let kernel = Kernel::create(&program, "lb_step").map_err(|e| e.to_string())?;
        let ib = DeviceSpread {
            gather: Mutex::new(
                Kernel::create(&program, "spread_gather").map_err(|e| e.to_string())?,
            ),
            interpolate: Mutex::new(
                Kernel::create(&program, "interpolate_records").map_err(|e| e.to_string())?,
            ),
            rec: dev.buffer::<f64>(1, true)?,
            rec_cap: 1,
            start: dev.buffer::<u32>(ny * nz + 1, true)?,
            start_staging: Vec::new(),
            rows: dev.buffer::<i32>(ny * nz, true)?,
            out: dev.buffer::<f64>(1, false)?,
            out_cap: 1,
            order: Vec::new(),
            width: None,
            gathered_at: None,
            steps: 0,
        };
        let f = dev.buffer::<S>(Q * cells, false)?;
        let g = match streaming {
            Streaming::TwoLattice => dev.buffer::<S>(Q * cells, false)?,
            Streaming::Aa => dev.buffer::<S>(1, false)?,
        };
        let force_buf = dev.buffer::<f64>(3 * cells, true)?;
        let mut slot_buf = dev.buffer::<i32>(ny * nz, true)?;
        let vel_buf = dev.buffer::<f64>(3 * cells, false)?;
        let mut wall_buf = dev.buffer::<f64>(10 * nx * ny, false)?;
        dev.write(&mut slot_buf, 0, &vec![-1; ny * nz])?;
        dev.write(&mut wall_buf, 0, &vec![0.0; 10 * nx * ny])?;
        let mut fl = Self {
            dev,
            kernel: Mutex::new(kernel),
            f,
            g,
            streaming,
            swapped: false,
            force_buf,
            slot_buf,
            vel_buf,
            wall_buf,
            size,
            tau,
            rates: crate::lattice::Rates::bgk(tau),
            boundary,
            steps: 0,
            force: ForceField::new(nx, ny, nz),
            uploaded_uniform: Some(None),
            step_u: Vec::new(),
            slots: Vec::new(),
            row_slot: vec![-1; ny * nz],
            staging: Vec::new(),
            mirror: Mutex::new(None),
            ib,
        };
        fl.try_init(|h| h.init_rest())?;
        Ok(fl)
    }

    /// The name of the device it runs on.
    pub fn device_name(&self) -> &str {
        self.dev.name()
    }

    /// How many steps so far spread the immersed boundary's forces on the device (the others
    /// took the force rows from the host).
    pub fn device_spread_steps(&self) -> u64 {
        self.ib.steps
    }

    /// Waits until every step asked for has run on the device (for timing).
    pub fn finish(&self) -> Result<(), String> {
        self.dev.queue.finish().map_err(|e| e.to_string())
    }

    /// A host fluid of the same lattice, in the AA pattern: it takes the device's populations
    /// in either layout ([`Fluid::set_populations_in_layout`]).
    fn host_fluid(&self) -> Fluid<S> {
        Fluid::<S>::with_streaming(self.size, self.tau, self.boundary, Streaming::Aa)
    }

    /// Initialises the populations through a host fluid (`init` on it), then uploads them.
    fn try_init(&mut self, init: impl FnOnce(&mut Fluid<S>)) -> Result<(), String> {
        let mut h = self.host_fluid();
        init(&mut h);
        let steps = self.steps;
        self.upload_populations(&h.export_populations(), steps)
    }

    fn upload_populations(&mut self, bytes: &[u8], steps: u64) -> Result<(), String> {
        let n = Q * self.cells_();
        if bytes.len() != n * S::BYTES {
            return Err(format!(
                "population data has {} bytes, expected {} ({Q} x {} cells x {} B, {})",
                bytes.len(),
                n * S::BYTES,
                self.cells_(),
                S::BYTES,
                S::NAME
            ));
        }
        let vals: Vec<S> = bytes.chunks_exact(S::BYTES).map(S::read_le).collect();
        self.dev.write(&mut self.f, 0, &vals)?;
        self.steps = steps;
        self.swapped = false;
        self.ib.width = None;
        *self.mirror.lock().unwrap() = None;
        Ok(())
    }

    /// The populations as the device holds them (in the swapped layout after an odd AA step).
    fn download_raw(&self) -> Result<Vec<u8>, String> {
        let mut vals = vec![S::default(); Q * self.cells_()];
        self.dev.read(&self.f, 0, &mut vals)?;
        let mut out = Vec::with_capacity(vals.len() * S::BYTES);
        for v in vals {
            v.write_le(&mut out);
        }
        Ok(out)
    }

    fn cells_(&self) -> usize {
        self.size.iter().product()
    }

    /// Runs `f` on a host copy of the current populations (taken once per step), with the
    /// force field of the last step (the velocity is (Σ c f* − F/2)/ρ).
    fn with_host<R>(&self, f: impl FnOnce(&Fluid<S>) -> R) -> R {
        let mut m = self.mirror.lock().unwrap();
        if m.as_ref().map(|(s, _)| *s) != Some(self.steps) {
            let mut h = match m.take() {
                Some((_, h)) => h,
                None => self.host_fluid(),
            };
            let bytes = Self::fail(self.download_raw());
            h.set_populations_in_layout(&bytes, self.steps, self.swapped)
                .expect("the device holds the lattice's populations");
            h.force = self.force.clone();
            if self.device_holds_force() {
                let nx = self.size[0];
                let packed = Self::fail(self.download_force_rows());
                for (k, &r) in self.slots.iter().enumerate() {
                    for (c, p) in h.force.f[r * nx..(r + 1) * nx]
                        .iter_mut()
                        .zip(packed[3 * nx * k..].chunks_exact(3))
                    {
                        *c = [p[0], p[1], p[2]];
                    }
                }
            }
            *m = Some((self.steps, h));
        }
        f(&m.as_ref().unwrap().1)
    }

    /// Uploads the force field where the device's copy differs: nothing when it is unchanged
    /// and uniform; else the slot of every row and the forced rows packed in one transfer.
    fn upload_force(&mut self) -> Result<(), String> {
        if self.device_holds_force() {
            // the last step's rows, gathered on the device, and not rewritten on the host
            return Ok(());
        }
        let uniform_only = self.force.is_uniform_only();
        if uniform_only && self.uploaded_uniform == Some(self.force.uniform()) {
            return Ok(());
        }
        let nx = self.size[0];
        self.plan_slots()?;
        let cells = self.force.cells();
        self.staging.clear();
        for &r in &self.slots {
            self.staging.extend(
                cells[r * nx..(r + 1) * nx]
                    .iter()
                    .flat_map(|c| c.iter().copied()),
            );
        }
        self.dev.write(&mut self.force_buf, 0, &self.staging)?;
        self.uploaded_uniform = uniform_only.then(|| self.force.uniform());
        Ok(())
    }

    /// Gives every active row of the host's force field a slot (in row order) and uploads the
    /// slot map, and its inverse for the spreading kernel, where it changed.
    fn plan_slots(&mut self) -> Result<(), String> {
        self.slots.clear();
        let mut changed = false;
        for (r, s) in self.row_slot.iter_mut().enumerate() {
            let new = if self.force.row_active(r) {
                self.slots.push(r);
                self.slots.len() as i32 - 1
            } else {
                -1
            };
            changed |= *s != new;
            *s = new;
        }
        if changed {
            self.dev.write(&mut self.slot_buf, 0, &self.row_slot)?;
            let rows: Vec<i32> = self.slots.iter().map(|&r| r as i32).collect();
            self.dev.write(&mut self.ib.rows, 0, &rows)?;
        }
        Ok(())
    }

    /// Whether the device's force rows were gathered there and the host's field has not been
    /// cleared since (its active cells are then stale).
    fn device_holds_force(&self) -> bool {
        self.ib.gathered_at == Some(self.force.generation())
    }

    /// The forced rows as the device holds them, packed in slot order.
    fn download_force_rows(&self) -> Result<Vec<f64>, String> {
        let mut packed = vec![0.0; 3 * self.size[0] * self.slots.len()];
        self.dev.read(&self.force_buf, 0, &mut packed)?;
        Ok(packed)
    }

    /// One step whose forced rows are gathered on the device from the stencil records `r`
    /// (the rows the host marked active with [`ForceField::plan_rows`]).
    fn try_step_gathered(&mut self, r: crate::fluid::SpreadRecords<'_>) -> Result<(), String> {
        let [nx, ny, nz] = self.size;
        self.plan_slots()?;
        let n_rec = r.order.len();
        self.ib.start_staging.clear();
        self.ib.start_staging.extend(
            r.start
                .iter()
                .map(|&v| u32::try_from(v).expect("fewer than 2³² nodes")),
        );
        self.dev
            .write(&mut self.ib.start, 0, &self.ib.start_staging)?;
        if r.stencils.len() > self.ib.rec_cap {
            self.ib.rec_cap = r.stencils.len().next_power_of_two();
            self.ib.rec = self.dev.buffer::<f64>(self.ib.rec_cap, true)?;
        }
        if 3 * n_rec > self.ib.out_cap {
            self.ib.out_cap = (3 * n_rec).next_power_of_two();
            self.ib.out = self.dev.buffer::<f64>(self.ib.out_cap, false)?;
        }
        self.dev.write(&mut self.ib.rec, 0, r.stencils)?;
        if !self.slots.is_empty() {
            let g = self.force.uniform().unwrap_or([0.0; 3]);
            let (nxi, nyi, nzi) = (nx as cl_int, ny as cl_int, nz as cl_int);
            let (pz, w) = (r.periodic_z as cl_int, r.width as cl_int);
            let kernel = self.ib.gather.lock().unwrap();
            // SAFETY: the arguments are the kernel's, in order, with its types; the global
            // range [nx, slots] indexes the packed force rows, and the records and bucket
            // offsets were written above.
            unsafe {
                ExecuteKernel::new(&kernel)
                    .set_arg(&self.ib.rec)
                    .set_arg(&self.ib.start)
                    .set_arg(&self.ib.rows)
                    .set_arg(&self.force_buf)
                    .set_arg(&nxi)
                    .set_arg(&nyi)
                    .set_arg(&nzi)
                    .set_arg(&pz)
                    .set_arg(&w)
                    .set_arg(&g[0])
                    .set_arg(&g[1])
                    .set_arg(&g[2])
                    .set_global_work_sizes(&[nx, self.slots.len()])
                    .enqueue_nd_range(&self.dev.queue)
                    .map_err(|e| format!("the spreading kernel on `{}`: {e}", self.dev.name))?;
            }
        }
        self.uploaded_uniform = None;
        self.ib.gathered_at = Some(self.force.generation());
        self.run_step(false)?;
        self.ib.order.clear();
        self.ib.order.extend_from_slice(r.order);
        self.ib.width = Some(r.width);
        self.ib.steps += 1;
        Ok(())
    }

    /// The interpolation of the last gathered step on the device (module docs), into `out`.
    fn try_interpolate_on_device(&self, width: usize, out: &mut [[f64; 3]]) -> Result<(), String> {
        let [nx, ny, nz] = self.size;
        let order = &self.ib.order;
        let n_rec = order.len();
        if n_rec == 0 {
            return Ok(());
        }
        {
            let (nxi, nyi, nzi) = (nx as cl_int, ny as cl_int, nz as cl_int);
            let (buckets, w, n) = ((ny * nz) as cl_int, width as cl_int, n_rec as cl_uint);
            let kernel = self.ib.interpolate.lock().unwrap();
            // SAFETY: the arguments are the kernel's, in order, with its types; the records,
            // bucket offsets and slot map are those of the step just taken, and `out` holds
            // 3 values per record.
            unsafe {
                ExecuteKernel::new(&kernel)
                    .set_arg(&self.ib.rec)
                    .set_arg(&self.ib.start)
                    .set_arg(&buckets)
                    .set_arg(&self.slot_buf)
                    .set_arg(&self.vel_buf)
                    .set_arg(&self.ib.out)
                    .set_arg(&n)
                    .set_arg(&nxi)
                    .set_arg(&nyi)
                    .set_arg(&nzi)
                    .set_arg(&w)
                    .set_global_work_size(n_rec)
                    .enqueue_nd_range(&self.dev.queue)
                    .map_err(|e| format!("the interpolation kernel on `{}`: {e}", self.dev.name))?;
            }
        }
        let mut u = vec![0.0; 3 * n_rec];
        self.dev.read(&self.ib.out, 0, &mut u)?;
        for (&node, v) in order.iter().zip(u.chunks_exact(3)) {
            out[node as usize] = [v[0], v[1], v[2]];
        }
        Ok(())
    }

    fn try_step(&mut self) -> Result<(), String> {
        self.upload_force()?;
        self.run_step(true)
    }

    /// The fluid kernel of one step on the force rows the device holds; `download_velocity`:
    /// read the forced rows' step velocity back for the host's interpolation (when kept).
    fn run_step(&mut self, download_velocity: bool) -> Result<(), String> {
        self.ib.width = None;
        let [nx, ny, nz] = self.size;
        let (wb, ub, wt, ut) = match self.boundary {
            ZBoundary::Walls { bottom, top } => (1, bottom, 1, top),
            ZBoundary::Periodic => (0, [0.0; 3], 0, [0.0; 3]),
        };
        let keep: cl_int = (!self.step_u.is_empty()) as cl_int;
        let omega: cl_double = self.rates.plus;
        let omega_m: cl_double = self.rates.minus;
        let mode: cl_int = match (self.streaming, self.swapped) {
            (Streaming::TwoLattice, _) => 0,
            (Streaming::Aa, false) => 1,
            (Streaming::Aa, true) => 2,
        };
        // The AA pattern reads and writes the one lattice.
        let dst = match self.streaming {
            Streaming::TwoLattice => &self.g,
            Streaming::Aa => &self.f,
        };
        let (nxi, nyi, nzi) = (nx as cl_int, ny as cl_int, nz as cl_int);
        let (wbi, wti): (cl_int, cl_int) = (wb, wt);
        {
            let kernel = self.kernel.lock().unwrap();
            let mut ek = ExecuteKernel::new(&kernel);
            // SAFETY: the arguments are the kernel's, in order, with the types it declares;
            // every buffer holds what the global range [nx, ny, nz] indexes.
            unsafe {
                ek.set_arg(&self.f)
                    .set_arg(dst)
                    .set_arg(&self.force_buf)
                    .set_arg(&self.slot_buf)
                    .set_arg(&self.vel_buf)
                    .set_arg(&keep)
                    .set_arg(&self.wall_buf)
                    .set_arg(&nxi)
                    .set_arg(&nyi)
                    .set_arg(&nzi)
                    .set_arg(&omega)
                    .set_arg(&omega_m)
                    .set_arg(&mode)
                    .set_arg(&wbi)
                    .set_arg(&wti);
                for v in ub.iter().chain(&ut) {
                    ek.set_arg(v);
                }
                ek.set_global_work_sizes(&[nx, ny, nz])
                    .enqueue_nd_range(&self.dev.queue)
                    .map_err(|e| format!("the fluid kernel on `{}`: {e}", self.dev.name))?;
            }
        }
        match self.streaming {
            Streaming::TwoLattice => std::mem::swap(&mut self.f, &mut self.g),
            Streaming::Aa => self.swapped = !self.swapped,
        }
        self.steps += 1;
        if download_velocity && !self.step_u.is_empty() && !self.slots.is_empty() {
            // The velocity of the forced rows, for the interpolation: one packed read.
            self.staging.resize(3 * nx * self.slots.len(), 0.0);
            self.dev.read(&self.vel_buf, 0, &mut self.staging)?;
            for (k, &r) in self.slots.iter().enumerate() {
                let packed = &self.staging[3 * nx * k..3 * nx * (k + 1)];
                for (u, p) in self.step_u[r * nx..(r + 1) * nx]
                    .iter_mut()
                    .zip(packed.chunks_exact(3))
                {
                    *u = [p[0], p[1], p[2]];
                }
            }
        }
        Ok(())
    }

    /// The momentum exchanged with the walls in the last step, summed as the CPU sums it
    /// (per row y: each wall direction's links over x in order, the directions in order;
    /// then the rows in y order, [`crate::fluid::sum_wall_rows`]), so that it is the CPU's
    /// number when the populations are.
    pub fn wall_exchange(&self) -> WallExchange {
        let ZBoundary::Walls { .. } = self.boundary else {
            return WallExchange::default();
        };
        let [nx, ny, _] = self.size;
        let plane = nx * ny;
        let mut w = vec![0.0; 10 * plane];
        self.dev
            .read(&self.wall_buf, 0, &mut w)
            .unwrap_or_else(|e| panic!("GPU fluid: {e}"));
        let rows: Vec<WallExchange> = (0..ny)
            .map(|y| {
                let mut row = WallExchange::default();
                let mut slot = [0usize; 2];
                for i in 0..Q {
                    let cz = CF[i][2];
                    if cz == 0.0 {
                        continue;
                    }
                    let (acc, s) = if cz > 0.0 {
                        (&mut row.bottom, slot[0])
                    } else {
                        (&mut row.top, 5 + slot[1])
                    };
                    slot[(cz < 0.0) as usize] += 1;
                    let sum: f64 = w[s * plane + y * nx..][..nx].iter().fold(0.0, |a, v| a + v);
                    let m = sum + 2.0 * W[i] * nx as f64;
                    for a in 0..3 {
                        acc[a] -= CF[i][a] * m;
                    }
                }
                row
            })
            .collect();
        crate::fluid::sum_wall_rows(&rows)
    }

    fn fail<T>(r: Result<T, String>) -> T {
        r.unwrap_or_else(|e| panic!("GPU fluid: {e}"))
    }
}

impl<S: GpuStorage> FluidSolver for GpuFluid<S> {
    fn step(&mut self) {
        Self::fail(self.try_step())
    }
    fn finish(&self) {
        Self::fail(GpuFluid::finish(self))
    }
    fn size(&self) -> [usize; 3] {
        self.size
    }
    fn cells(&self) -> usize {
        self.cells_()
    }
    fn index(&self, x: usize, y: usize, z: usize) -> usize {
        let [nx, ny, _] = self.size;
        x + nx * (y + ny * z)
    }
    fn force_field(&mut self) -> &mut ForceField {
        &mut self.force
    }
    fn init_couette(&mut self, shear_rate: f64) {
        Self::fail(self.try_init(|h| h.init_couette(shear_rate)))
    }
    fn init_rest(&mut self) {
        Self::fail(self.try_init(|h| h.init_rest()))
    }
    fn init_uniform(&mut self, u: [f64; 3]) {
        Self::fail(self.try_init(|h| h.init_uniform(u)))
    }
    fn stats(&self) -> FieldStats {
        self.with_host(|h| h.stats())
    }
    fn mass(&self) -> f64 {
        self.with_host(|h| h.mass())
    }
    fn momentum(&self) -> [f64; 3] {
        self.with_host(|h| h.momentum())
    }
    fn max_speed(&self) -> (f64, usize) {
        self.with_host(|h| h.max_speed())
    }
    fn wall_shear_stress(&self) -> (f64, f64) {
        let [nx, ny, _] = self.size;
        let area = (nx * ny) as f64;
        let wall = self.wall_exchange();
        (-wall.top[0] / area, wall.bottom[0] / area)
    }
    fn fields(&self) -> (Vec<f64>, Vec<[f64; 3]>) {
        self.with_host(|h| h.fields())
    }
    fn steps(&self) -> u64 {
        self.steps
    }
    fn precision(&self) -> &'static str {
        S::NAME
    }
    fn export_populations(&self) -> Vec<u8> {
        if self.swapped {
            // the CPU's mapping from the swapped layout to the canonical one
            self.with_host(|h| h.export_populations())
        } else {
            Self::fail(self.download_raw())
        }
    }
    fn import_populations(&mut self, bytes: &[u8], steps: u64) -> Result<(), String> {
        self.upload_populations(bytes, steps)
    }
    fn set_rates(&mut self, rates: crate::lattice::Rates) -> Result<(), String> {
        rates.check(self.tau)?;
        self.rates = rates;
        Ok(())
    }
    fn step_filling(&mut self, src: &dyn crate::fluid::RowForces) {
        match src.records() {
            // (a stencil wider than the box would cover a cell twice: the host sums that)
            Some(r) if self.size[0] >= r.width && !self.step_u.is_empty() => {
                Self::fail(self.try_step_gathered(r))
            }
            _ => {
                let ny = self.size[1];
                self.force.fill_active_rows(ny, src);
                self.step();
            }
        }
    }
    fn keep_step_velocity(&mut self, on: bool) {
        self.step_u = if on {
            vec![[0.0; 3]; self.cells_()]
        } else {
            Vec::new()
        };
    }
    fn interpolate(
        &self,
        grid: &Grid,
        k: KernelKind,
        positions: &[[f64; 3]],
        out: &mut [[f64; 3]],
    ) {
        if let Some(width) = self.ib.width {
            // The step velocity stayed on the device: only the nodes just spread can be read.
            assert!(
                self.ib.order.len() == positions.len() && width == k.width(),
                "GPU fluid: after a step spread on the device, interpolate the {} nodes spread \
                 with the {width}-point kernel (asked: {} nodes, {}-point)",
                self.ib.order.len(),
                positions.len(),
                k.width()
            );
            return Self::fail(self.try_interpolate_on_device(width, out));
        }
        let nx = self.size[0];
        let u = &self.step_u;
        ibm::interpolate_rows(
            grid,
            k,
            positions,
            |row: usize, x: usize| u[row * nx + x],
            out,
        )
    }
}
