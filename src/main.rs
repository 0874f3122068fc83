/// A closed pipe on stdout (`capsflow bench | head -1`) ends the program as a SIGPIPE would
/// (status 128 + 13), without a panic message; every other panic is reported as usual.
fn quiet_on_broken_pipe() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let p = info.payload();
        let msg = p
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| p.downcast_ref::<&str>().copied())
            .unwrap_or("");
        if msg.starts_with("failed printing to stdout") && msg.contains("Broken pipe") {
            std::process::exit(141);
        }
        default(info)
    }));
}

fn main() {
    quiet_on_broken_pipe();
    // With the feature `mpi`, every process initialises MPI; a launch on several ranks
    // (`mpirun -np K capsflow run ...`) makes the run distributed. An error on any rank ends
    // them all (the others would wait forever in the next collective).
    #[cfg(feature = "mpi")]
    let mpi = capsflow::parallel::mpi_comm::initialize().map(|(session, comm)| {
        let comm = std::sync::Arc::new(comm);
        capsflow::parallel::set_world(Some(comm.clone()));
        (session, comm)
    });
    if let Err(e) = capsflow::cli::main() {
        match capsflow::parallel::world() {
            Some(c) if c.rank() > 0 => eprintln!("error (rank {}): {e:#}", c.rank()),
            _ => eprintln!("error: {e:#}"),
        }
        #[cfg(feature = "mpi")]
        if let Some((_, comm)) = &mpi {
            if capsflow::parallel::world().is_some() {
                comm.abort(1);
            }
        }
        std::process::exit(1);
    }
}
