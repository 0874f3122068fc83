//! The MPI transport (feature `mpi`, the rsmpi crate over Open MPI): [`Comm`] on
//! `MPI_COMM_WORLD`. MPI is initialised with `MPI_THREAD_FUNNELED`: rayon threads compute inside
//! each rank, only the main thread calls MPI.

use super::Comm;
use mpi::datatype::{Partition, PartitionMut};
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use mpi::Count;

/// Tag of the pairwise exchange.
const TAG_PAIR: i32 = 13;
/// Tag of the gather to rank 0.
const TAG_GATHER: i32 = 14;

/// The largest message of [`MpiComm::gather_bytes`]: 1 GiB, well inside MPI's `int` counts;
/// `CAPSFLOW_MPI_CHUNK_BYTES` sets another (the tests use a small one to cut a checkpoint
/// into many messages).
fn chunk_bytes() -> usize {
    std::env::var("CAPSFLOW_MPI_CHUNK_BYTES")
        .ok()
        .and_then(|v| v.parse().ok())
        .filter(|&n: &usize| n > 0)
        .unwrap_or(1 << 30)
}

/// `MPI_COMM_WORLD` of an initialised MPI environment.
pub struct MpiComm {
    world: SimpleCommunicator,
}

// SAFETY: MPI is initialised with MPI_THREAD_FUNNELED and the communicator is only ever used by
// the thread that initialised it (the run loop on the main thread); rayon's worker threads
// never see it. Send + Sync are needed only because the fluid that holds it is shared with
// those workers by reference.
unsafe impl Send for MpiComm {}
unsafe impl Sync for MpiComm {}

/// Keeps MPI initialised; finalises it when dropped (at the end of `main`).
pub struct MpiSession {
    _universe: mpi::environment::Universe,
}

/// Initialises MPI; `None` when it is already initialised.
pub fn initialize() -> Option<(MpiSession, MpiComm)> {
    let (universe, _) = mpi::initialize_with_threading(mpi::Threading::Funneled)?;
    let world = universe.world();
    Some((
        MpiSession {
            _universe: universe,
        },
        MpiComm { world },
    ))
}

impl MpiComm {
    /// Ends every rank at once with `code` (an error on one rank would otherwise leave the
    /// others waiting in the next collective).
    pub fn abort(&self, code: i32) -> ! {
        self.world.abort(code)
    }

    fn counts(&self, n: usize) -> Vec<Count> {
        let mut counts = vec![0 as Count; self.world.size() as usize];
        self.world.all_gather_into(&(n as Count), &mut counts[..]);
        counts
    }
}

fn displacements(counts: &[Count]) -> Vec<Count> {
    counts
        .iter()
        .scan(0, |acc, &c| {
            let d = *acc;
            *acc += c;
            Some(d)
        })
        .collect()
}

fn split<T: Clone>(buf: &[T], counts: &[Count]) -> Vec<Vec<T>> {
    let mut out = Vec::with_capacity(counts.len());
    let mut at = 0;
    for &c in counts {
        out.push(buf[at..at + c as usize].to_vec());
        at += c as usize;
    }
    out
}

impl Comm for MpiComm {
    fn rank(&self) -> usize {
        self.world.rank() as usize
    }
    fn size(&self) -> usize {
        self.world.size() as usize
    }
    fn exchange(
        &self,
        dest: Option<usize>,
        send: &[f64],
        source: Option<usize>,
        recv_len: usize,
    ) -> Vec<f64> {
        let mut recv = vec![0.0; if source.is_some() { recv_len } else { 0 }];
        mpi::request::scope(|scope| {
            let sent = dest.map(|d| {
                self.world
                    .process_at_rank(d as i32)
                    .immediate_send_with_tag(scope, send, TAG_PAIR)
            });
            if let Some(s) = source {
                self.world
                    .process_at_rank(s as i32)
                    .receive_into_with_tag(&mut recv[..], TAG_PAIR);
            }
            if let Some(req) = sent {
                req.wait();
            }
        });
        recv
    }
    fn all_gather(&self, local: &[f64]) -> Vec<Vec<f64>> {
        let counts = self.counts(local.len());
        let displs = displacements(&counts);
        let total: Count = counts.iter().sum();
        let mut buf = vec![0.0; total as usize];
        {
            let mut part = PartitionMut::new(&mut buf[..], &counts[..], &displs[..]);
            self.world.all_gather_varcount_into(local, &mut part);
        }
        split(&buf, &counts)
    }
    fn all_to_all(&self, mut sends: Vec<Vec<f64>>) -> Vec<Vec<f64>> {
        let n = self.world.size() as usize;
        assert_eq!(sends.len(), n, "one buffer per rank");
        let me = self.world.rank() as usize;
        let own = std::mem::take(&mut sends[me]);
        let send_counts: Vec<Count> = sends.iter().map(|s| s.len() as Count).collect();
        let mut recv_counts = vec![0 as Count; n];
        self.world
            .all_to_all_into(&send_counts[..], &mut recv_counts[..]);
        let flat: Vec<f64> = sends.concat();
        let send_displs = displacements(&send_counts);
        let recv_displs = displacements(&recv_counts);
        let total: Count = recv_counts.iter().sum();
        let mut buf = vec![0.0; total as usize];
        {
            let part = Partition::new(&flat[..], &send_counts[..], &send_displs[..]);
            let mut into = PartitionMut::new(&mut buf[..], &recv_counts[..], &recv_displs[..]);
            self.world.all_to_all_varcount_into(&part, &mut into);
        }
        let mut out = split(&buf, &recv_counts);
        out[me] = own;
        out
    }
    /// Point to point, rank after rank, in messages of at most [`chunk_bytes`] bytes: a
    /// checkpoint of 256³ in f64 is 2.5 GB, beyond the `int` counts and displacements of a
    /// collective gather.
    fn gather_bytes(&self, local: &[u8]) -> Option<Vec<Vec<u8>>> {
        let chunk = chunk_bytes();
        let root = self.world.process_at_rank(0);
        if self.world.rank() != 0 {
            root.send_with_tag(&(local.len() as u64), TAG_GATHER);
            for c in local.chunks(chunk) {
                root.send_with_tag(c, TAG_GATHER);
            }
            return None;
        }
        let mut out = vec![local.to_vec()];
        for r in 1..self.world.size() {
            let from = self.world.process_at_rank(r);
            let (n, _) = from.receive_with_tag::<u64>(TAG_GATHER);
            let mut buf = vec![0u8; n as usize];
            for c in buf.chunks_mut(chunk) {
                from.receive_into_with_tag(c, TAG_GATHER);
            }
            out.push(buf);
        }
        Some(out)
    }
    fn max_i64(&self, v: i64) -> i64 {
        let mut out = 0i64;
        self.world
            .all_reduce_into(&v, &mut out, mpi::collective::SystemOperation::max());
        out
    }
}
