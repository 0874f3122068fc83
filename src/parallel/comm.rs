//! What the distributed run needs from its transport, and two transports: MPI (feature `mpi`,
//! `mpi_comm`) and in-process ranks on threads ([`ThreadComm`]), which run the same
//! decomposition, halo exchange and reductions in one process, so that the default test suite
//! checks the distributed algorithm without MPI installed.
//!
//! Every operation is collective: all ranks call it, in the same order. Values travel bit for
//! bit (f64 payloads are copied, never re-rounded), and gathers return rank order, so any
//! reduction done from them in a fixed order is the same on every rank and for every rank count.

use std::cell::RefCell;
use std::sync::{Arc, Barrier, Mutex};

/// A group of ranks and its collective operations.
pub trait Comm: Send + Sync {
    /// This rank, 0 … size − 1.
    fn rank(&self) -> usize;
    /// Number of ranks.
    fn size(&self) -> usize;
    /// Pairwise exchange: sends `send` to rank `dest` (if any) and returns what rank `source`
    /// (if any) sent to this one, `recv_len` values (the caller knows it from the geometry;
    /// empty without a source). Every rank calls it, with partners that match: rank a sends to
    /// b exactly when b receives from a.
    fn exchange(
        &self,
        dest: Option<usize>,
        send: &[f64],
        source: Option<usize>,
        recv_len: usize,
    ) -> Vec<f64>;
    /// Every rank's `local`, in rank order, on every rank.
    fn all_gather(&self, local: &[f64]) -> Vec<Vec<f64>>;
    /// Personalised exchange: `sends[q]` goes to rank q (`sends` has one entry per rank);
    /// returns what every rank sent to this one, in rank order. What a rank sends itself is
    /// moved, not copied through the transport.
    fn all_to_all(&self, sends: Vec<Vec<f64>>) -> Vec<Vec<f64>>;
    /// Every rank's `local`, in rank order, on rank 0; `None` on the others.
    fn gather_bytes(&self, local: &[u8]) -> Option<Vec<Vec<u8>>>;
    /// The largest of every rank's `v`.
    fn max_i64(&self, v: i64) -> i64;
}

thread_local! {
    static WORLD: RefCell<Option<Arc<dyn Comm>>> = const { RefCell::new(None) };
}

/// Makes `comm` the group of the runs started on this thread (`None`: serial). A group of one
/// rank counts as serial.
pub fn set_world(comm: Option<Arc<dyn Comm>>) {
    let comm = comm.filter(|c| c.size() > 1);
    WORLD.with(|w| *w.borrow_mut() = comm);
}

/// The group of this thread's runs, if they are distributed over more than one rank.
pub fn world() -> Option<Arc<dyn Comm>> {
    WORLD.with(|w| w.borrow().clone())
}

/// Is this the rank that writes the run's files (rank 0, or a serial run)?
pub fn is_root() -> bool {
    world().is_none_or(|c| c.rank() == 0)
}

/// The stop signal as all ranks agree on it: the largest signal number any rank has seen
/// (signals reach the ranks at different steps; they must stop at the same one).
pub fn agree_signal(local: Option<i32>) -> Option<i32> {
    match world() {
        None => local,
        Some(c) => match c.max_i64(local.map_or(0, i64::from)) {
            0 => None,
            s => Some(s as i32),
        },
    }
}

/// In-process ranks: `size` threads sharing slots, each collective a write, a barrier, a read
/// and a barrier.
pub struct ThreadComm {
    rank: usize,
    hub: Arc<Hub>,
}

struct Hub {
    size: usize,
    barrier: Barrier,
    floats: Mutex<Vec<Vec<f64>>>,
    /// `posts[from][to]` of an all-to-all exchange.
    posts: Mutex<Vec<Vec<Vec<f64>>>>,
    bytes: Mutex<Vec<Vec<u8>>>,
    ints: Mutex<Vec<i64>>,
}

impl ThreadComm {
    /// The `size` ranks of one group; hand one to each thread.
    pub fn group(size: usize) -> Vec<ThreadComm> {
        assert!(size > 0, "a group needs at least one rank");
        let hub = Arc::new(Hub {
            size,
            barrier: Barrier::new(size),
            floats: Mutex::new(vec![Vec::new(); size]),
            posts: Mutex::new(vec![Vec::new(); size]),
            bytes: Mutex::new(vec![Vec::new(); size]),
            ints: Mutex::new(vec![0; size]),
        });
        (0..size)
            .map(|rank| ThreadComm {
                rank,
                hub: Arc::clone(&hub),
            })
            .collect()
    }

    /// Runs `f(rank)` on `size` threads, each with its rank of one group as its world, and
    /// returns their results in rank order (a panic on any rank is re-raised).
    pub fn run<T: Send>(size: usize, f: impl Fn(usize) -> T + Sync) -> Vec<T> {
        let group = ThreadComm::group(size);
        std::thread::scope(|s| {
            let handles: Vec<_> = group
                .into_iter()
                .map(|c| {
                    let f = &f;
                    s.spawn(move || {
                        let rank = c.rank;
                        set_world(Some(Arc::new(c)));
                        let out = f(rank);
                        set_world(None);
                        out
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
                .collect()
        })
    }
}

impl Comm for ThreadComm {
    fn rank(&self) -> usize {
        self.rank
    }
    fn size(&self) -> usize {
        self.hub.size
    }
    fn exchange(
        &self,
        dest: Option<usize>,
        send: &[f64],
        source: Option<usize>,
        recv_len: usize,
    ) -> Vec<f64> {
        let mut sends = vec![Vec::new(); self.hub.size];
        if let Some(d) = dest {
            sends[d] = send.to_vec();
        }
        let mut got = self.all_to_all(sends);
        match source {
            Some(s) => {
                let v = std::mem::take(&mut got[s]);
                assert_eq!(v.len(), recv_len, "exchange: rank {s} sent another length");
                v
            }
            None => Vec::new(),
        }
    }
    fn all_gather(&self, local: &[f64]) -> Vec<Vec<f64>> {
        self.hub.floats.lock().unwrap()[self.rank] = local.to_vec();
        self.hub.barrier.wait();
        let out = self.hub.floats.lock().unwrap().iter().cloned().collect();
        self.hub.barrier.wait();
        out
    }
    fn all_to_all(&self, mut sends: Vec<Vec<f64>>) -> Vec<Vec<f64>> {
        assert_eq!(sends.len(), self.hub.size, "one buffer per rank");
        let own = std::mem::take(&mut sends[self.rank]);
        self.hub.posts.lock().unwrap()[self.rank] = sends;
        self.hub.barrier.wait();
        let mut out: Vec<Vec<f64>> = self
            .hub
            .posts
            .lock()
            .unwrap()
            .iter()
            .map(|from| from[self.rank].clone())
            .collect();
        self.hub.barrier.wait();
        out[self.rank] = own;
        out
    }
    fn gather_bytes(&self, local: &[u8]) -> Option<Vec<Vec<u8>>> {
        self.hub.bytes.lock().unwrap()[self.rank] = local.to_vec();
        self.hub.barrier.wait();
        let out = (self.rank == 0).then(|| std::mem::take(&mut *self.hub.bytes.lock().unwrap()));
        if self.rank == 0 {
            *self.hub.bytes.lock().unwrap() = vec![Vec::new(); self.hub.size];
        }
        self.hub.barrier.wait();
        out
    }
    fn max_i64(&self, v: i64) -> i64 {
        self.hub.ints.lock().unwrap()[self.rank] = v;
        self.hub.barrier.wait();
        let m = *self.hub.ints.lock().unwrap().iter().max().expect("a rank");
        self.hub.barrier.wait();
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thread_ranks_exchange_around_the_ring_and_gather_in_rank_order() {
        for size in [1, 2, 3, 4] {
            let out = ThreadComm::run(size, |rank| {
                let c = world();
                let c: &dyn Comm = match &c {
                    Some(c) => &**c,
                    None => {
                        // One rank is serial: no world.
                        assert_eq!(size, 1);
                        return true;
                    }
                };
                assert_eq!((c.rank(), c.size()), (rank, size));
                let r = rank as f64;
                // Around the ring: to the next rank, from the previous one.
                let (prev, next) = ((rank + size - 1) % size, (rank + 1) % size);
                let got = c.exchange(Some(next), &[r, 1.0], Some(prev), 2);
                assert_eq!(got, vec![prev as f64, 1.0]);
                let all = c.all_gather(&vec![r; rank + 1]);
                for (k, v) in all.iter().enumerate() {
                    assert_eq!(v, &vec![k as f64; k + 1]);
                }
                // Rank r sends to q the values [r, q] repeated r + 1 times.
                let sends: Vec<Vec<f64>> =
                    (0..size).map(|q| [r, q as f64].repeat(rank + 1)).collect();
                let got = c.all_to_all(sends);
                for (q, v) in got.iter().enumerate() {
                    assert_eq!(v, &[q as f64, r].repeat(q + 1));
                }
                let g = c.gather_bytes(&[rank as u8; 2]);
                assert_eq!(g.is_some(), rank == 0);
                if let Some(g) = g {
                    assert_eq!(g, (0..size).map(|k| vec![k as u8; 2]).collect::<Vec<_>>());
                }
                assert_eq!(c.max_i64(rank as i64 * 3), (size as i64 - 1) * 3);
                // Each rank sends [r; r + 1] two ranks up; rank 0 and 1 receive nothing.
                let dest = (rank + 2 < size).then_some(rank + 2);
                let source = rank.checked_sub(2);
                let got = c.exchange(dest, &vec![r; rank + 1], source, rank.saturating_sub(1));
                assert_eq!(got, source.map_or(vec![], |s| vec![s as f64; s + 1]));
                assert_eq!(is_root(), rank == 0);
                true
            });
            assert_eq!(out.len(), size);
        }
    }
}
