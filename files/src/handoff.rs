//! The real-time loops' end of a bounded, preallocated channel to a writer thread
//! (the trace rows' [`crate::trace::RowSink`], the latency recorder of
//! `teleop-runtime`): a send never waits and, while the channel has room, never
//! allocates.

use std::collections::VecDeque;
use std::sync::mpsc;

/// The loop's end of a bounded channel: [`Handoff::send`] never waits, and never
/// allocates while the channel has room; what it refuses waits in a backlog, in
/// order.
pub struct Handoff<T> {
    tx: Option<mpsc::SyncSender<T>>,
    /// Items the channel had no room for, oldest first. Reserved for a channel's
    /// worth, so that steady state (at most one item here, for the moment of a
    /// send) does not allocate; it grows only while the writer lags.
    backlog: VecDeque<T>,
}

impl<T> Handoff<T> {
    pub fn new(tx: mpsc::SyncSender<T>, capacity: usize) -> Self {
        Handoff {
            tx: Some(tx),
            backlog: VecDeque::with_capacity(capacity),
        }
    }

    /// Sends `item` after the backlog, keeping in the backlog what the channel has no
    /// room for.
    pub fn send(&mut self, item: T) {
        self.push(item);
        let Some(tx) = &self.tx else {
            self.backlog.clear();
            return;
        };
        while let Some(item) = self.backlog.pop_front() {
            match tx.try_send(item) {
                Ok(()) => {}
                Err(mpsc::TrySendError::Full(item)) => {
                    self.backlog.push_front(item);
                    return;
                }
                // The writer stopped on an error, which its join reports; what it
                // has not taken cannot be written.
                Err(mpsc::TrySendError::Disconnected(_)) => {
                    self.backlog.clear();
                    return;
                }
            }
        }
    }

    /// Items waiting for room in the channel (0 in steady state).
    pub fn backlog(&self) -> usize {
        self.backlog.len()
    }

    /// Queues `item` behind the backlog without sending.
    pub fn push(&mut self, item: T) {
        self.backlog.push_back(item);
    }

    /// Sends the backlog, waiting for room (at the end, off the loop: the writer
    /// drains the channel, or has stopped and the send fails), and closes the
    /// channel.
    pub fn close(&mut self) {
        if let Some(tx) = self.tx.take() {
            for item in self.backlog.drain(..) {
                if tx.send(item).is_err() {
                    break;
                }
            }
        }
        self.backlog.clear();
    }
}

impl<T> Drop for Handoff<T> {
    /// Whatever drops the loop's end, every queued item still reaches the writer.
    fn drop(&mut self) {
        self.close();
    }
}
