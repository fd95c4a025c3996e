//! An in-process server on its own runtime thread, for the integration tests.

use std::net::SocketAddr;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use collic_server::{Server, ServerConfig};

/// A server bound by [`spawn`]: it runs until [`Running::stop`] or drop.
pub struct Running {
    /// Where it listens.
    pub addr: SocketAddr,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<JoinHandle<()>>,
}

impl Running {
    /// Stops the server gracefully and waits for its thread; `Err` when
    /// that thread panicked. Stopping twice is a no-op.
    pub fn stop(&mut self) -> std::thread::Result<()> {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        match self.thread.take() {
            Some(t) => t.join(),
            None => Ok(()),
        }
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.stop();
    }
}

/// Binds `config` with the test runner on a two-thread runtime of its own
/// thread and returns once the server listens.
pub fn spawn(config: ServerConfig) -> Running {
    let (addr_tx, addr_rx) = std::sync::mpsc::channel();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let thread = std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .expect("runtime");
        rt.block_on(async move {
            let server = Server::bind(&config, Arc::new(super::runner::TestRunner))
                .await
                .expect("bind");
            addr_tx
                .send(server.local_addr().expect("addr"))
                .expect("send addr");
            server
                .run_until(async move {
                    let _ = stop_rx.await;
                })
                .await
                .expect("serve");
        });
    });
    let addr = addr_rx
        .recv_timeout(Duration::from_secs(30))
        .expect("server start");
    Running {
        addr,
        stop: Some(stop_tx),
        thread: Some(thread),
    }
}
