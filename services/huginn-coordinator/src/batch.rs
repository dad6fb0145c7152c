//! Coalescing of concurrent requests into one call: while one batch is being handled, the
//! requests that arrive meanwhile wait and go together in the next. Under light load a
//! request goes alone at once (no timer); under heavy load one Postgres transaction serves
//! hundreds of requests, which is what makes a lease cost less than a commit.

use std::future::Future;
use std::sync::Arc;
use tokio::sync::{Mutex, OwnedMutexGuard, mpsc, oneshot};

type Envelope<Req, Resp> = (Req, oneshot::Sender<Resp>);

/// Held by the batch in the first stage of a staged handler ([`Batcher::spawn_staged`]);
/// dropping it lets the next lane take its batch.
pub struct FirstStage(#[allow(dead_code)] OwnedMutexGuard<()>);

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
        Self::spawn_staged(lanes, max_batch, move |requests, first_stage: FirstStage| {
            let answered = handle(requests);
            async move {
                let responses = answered.await;
                drop(first_stage);
                responses
            }
        })
    }

    /// As [`Batcher::spawn`], for a `handle` that works in stages: a lane takes its batch
    /// only once no other lane is in the first stage, and `handle` drops the [`FirstStage`]
    /// it is given when its first stage is done. So with two lanes one batch's first stage
    /// runs while the previous batch is in its second, and each batch still holds every
    /// request that arrived while the first stage was busy (a lane that took its batch at
    /// once would take only the few that arrived since the last one).
    pub fn spawn_staged<F, Fut>(lanes: usize, max_batch: usize, handle: F) -> Self
    where
        F: Fn(Vec<Req>, FirstStage) -> Fut + Send + Sync + 'static,
        Fut: Future<Output = Vec<Resp>> + Send + 'static,
    {
        let (tx, rx) = mpsc::channel::<Envelope<Req, Resp>>(max_batch * lanes * 4);
        let rx = Arc::new(Mutex::new(rx));
        let first_stage = Arc::new(Mutex::new(()));
        let handle = Arc::new(handle);
        for _ in 0..lanes.max(1) {
            let rx = rx.clone();
            let first_stage = first_stage.clone();
            let handle = handle.clone();
            tokio::spawn(async move {
                loop {
                    let mut batch = Vec::new();
                    let stage = {
                        let mut rx = rx.lock().await;
                        let Some(first) = rx.recv().await else { return };
                        batch.push(first);
                        // Waiting here (holding the receiver) lets the requests pile up for
                        // this batch while another lane's batch is in the first stage.
                        let stage = first_stage.clone().lock_owned().await;
                        while batch.len() < max_batch {
                            match rx.try_recv() {
                                Ok(next) => batch.push(next),
                                Err(_) => break,
                            }
                        }
                        FirstStage(stage)
                    };
                    let (requests, replies): (Vec<Req>, Vec<oneshot::Sender<Resp>>) = batch.into_iter().unzip();
                    let responses = handle(requests, stage).await;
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

    /// Two staged lanes: never two batches in the first stage at once, yet a batch's first
    /// stage runs while another batch is in its second.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn staged_lanes_overlap_only_across_stages() {
        #[derive(Default)]
        struct Seen {
            in_first: AtomicUsize,
            in_second: AtomicUsize,
            most_in_first: AtomicUsize,
            first_during_second: AtomicUsize,
            batches: AtomicUsize,
        }
        let seen = Arc::new(Seen::default());
        let observed = seen.clone();
        let batcher = Batcher::spawn_staged(2, 64, move |xs: Vec<u32>, first_stage: FirstStage| {
            let seen = observed.clone();
            async move {
                seen.batches.fetch_add(1, Ordering::SeqCst);
                let now_in_first = seen.in_first.fetch_add(1, Ordering::SeqCst) + 1;
                seen.most_in_first.fetch_max(now_in_first, Ordering::SeqCst);
                if seen.in_second.load(Ordering::SeqCst) > 0 {
                    seen.first_during_second.fetch_add(1, Ordering::SeqCst);
                }
                tokio::time::sleep(std::time::Duration::from_millis(5)).await;
                seen.in_first.fetch_sub(1, Ordering::SeqCst);
                drop(first_stage);
                seen.in_second.fetch_add(1, Ordering::SeqCst);
                tokio::time::sleep(std::time::Duration::from_millis(20)).await;
                seen.in_second.fetch_sub(1, Ordering::SeqCst);
                xs.into_iter().map(|x| x + 1).collect()
            }
        });
        let tasks: Vec<_> = (0..300u32)
            .map(|i| {
                let b = batcher.clone();
                tokio::spawn(async move {
                    // Arrivals spread over ~60 ms, so batches keep coming while others work.
                    tokio::time::sleep(std::time::Duration::from_millis(u64::from(i % 30) * 2)).await;
                    (i, b.call(i).await)
                })
            })
            .collect();
        for t in tasks {
            let (i, r) = t.await.unwrap();
            assert_eq!(r, Some(i + 1));
        }
        assert_eq!(
            seen.most_in_first.load(Ordering::SeqCst),
            1,
            "two batches were in the first stage at once"
        );
        assert!(
            seen.first_during_second.load(Ordering::SeqCst) > 0,
            "no batch began its first stage while another was in its second"
        );
        let n = seen.batches.load(Ordering::SeqCst);
        assert!(n < 300, "300 requests took {n} batches");
    }
}
