//! Coalescing of concurrent requests into one call: while one batch is being handled, the
//! requests that arrive meanwhile wait and go together in the next. Under light load a
//! request goes alone at once (no timer); under heavy load one Postgres transaction serves
//! hundreds of requests, which is what makes a lease cost less than a commit.

use std::future::Future;
use std::sync::Arc;
use tokio::sync::{Mutex, mpsc, oneshot};

type Envelope<Req, Resp> = (Req, oneshot::Sender<Resp>);

pub struct Batcher<Req, Resp> {
    tx: mpsc::Sender<Envelope<Req, Resp>>,
}

impl<Req, Resp> Clone for Batcher<Req, Resp> {
    fn clone(&self) -> Self {
        Self { tx: self.tx.clone() }
    }
}

impl<Req: Send + 'static, Resp: Send + 'static> Batcher<Req, Resp> {
    /// `handle` answers a batch with one response per request, in order. `lanes` batches
    /// may be in flight at once; each holds at most `max_batch` requests.
    pub fn spawn<F, Fut>(lanes: usize, max_batch: usize, handle: F) -> Self
    where
        F: Fn(Vec<Req>) -> Fut + Send + Sync + 'static,
        Fut: Future<Output = Vec<Resp>> + Send + 'static,
    {
        let (tx, rx) = mpsc::channel::<Envelope<Req, Resp>>(max_batch * lanes * 4);
        let rx = Arc::new(Mutex::new(rx));
        let handle = Arc::new(handle);
        for _ in 0..lanes.max(1) {
            let rx = rx.clone();
            let handle = handle.clone();
            tokio::spawn(async move {
                loop {
                    let mut batch = Vec::new();
                    {
                        let mut rx = rx.lock().await;
                        let Some(first) = rx.recv().await else { return };
                        batch.push(first);
                        while batch.len() < max_batch {
                            match rx.try_recv() {
                                Ok(next) => batch.push(next),
                                Err(_) => break,
                            }
                        }
                    }
                    let (requests, replies): (Vec<Req>, Vec<oneshot::Sender<Resp>>) = batch.into_iter().unzip();
                    let responses = handle(requests).await;
                    debug_assert_eq!(responses.len(), replies.len());
                    for (reply, response) in replies.into_iter().zip(responses) {
                        // The caller may have gone (its RPC was cancelled): nothing to do.
                        let _ = reply.send(response);
                    }
                }
            });
        }
        Self { tx }
    }

    /// Sends one request and waits for its response; `None` if the batcher has stopped.
    pub async fn call(&self, request: Req) -> Option<Resp> {
        let (reply, response) = oneshot::channel();
        self.tx.send((request, reply)).await.ok()?;
        response.await.ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};

    #[tokio::test]
    async fn every_request_gets_its_own_answer_and_load_makes_batches() {
        let calls = Arc::new(AtomicUsize::new(0));
        let counted = calls.clone();
        let batcher = Batcher::spawn(1, 64, move |xs: Vec<u32>| {
            counted.fetch_add(1, Ordering::SeqCst);
            async move {
                tokio::time::sleep(std::time::Duration::from_millis(5)).await;
                xs.into_iter().map(|x| x * 2).collect()
            }
        });
        let tasks: Vec<_> = (0..200u32)
            .map(|i| {
                let b = batcher.clone();
                tokio::spawn(async move { (i, b.call(i).await) })
            })
            .collect();
        for t in tasks {
            let (i, r) = t.await.unwrap();
            assert_eq!(r, Some(i * 2));
        }
        let n = calls.load(Ordering::SeqCst);
        assert!(n < 200, "200 concurrent requests took {n} batches");
    }
}
