//! A reference-counted pointer whose storage comes from a fixed pool, so that loaning a sample
//! allocates nothing.
//!
//! iceoryx2 keeps a small piece of per-loan bookkeeping (the chunk's offset and a handle to the
//! publisher) behind its service type's `ArcThreadSafetyPolicy`. The stock `ipc::Service` uses
//! `Rc`, so every `loan` calls the global allocator once and every `send` frees it again: one
//! `malloc`/`free` pair per sample inside every fixed-rate loop. [`PooledRc`] is the same
//! single-threaded policy with its blocks taken from a pool reserved when the process opens its
//! node ([`reserve`]); a block goes back to the pool when the last reference drops.
//!
//! The pool is a lock-free bounded queue of free blocks (`crossbeam-queue`'s `ArrayQueue`): taking
//! and returning a block is one CAS each, never a lock or a syscall. Values that do not fit a block
//! (the ports' own shared state, created once when a port opens) and loans beyond the pool's
//! capacity fall back to the heap; [`stats`] counts them so a test or a heartbeat can see it.

use crossbeam_queue::ArrayQueue;
use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
use iceoryx2_cal::arc_sync_policy::{ArcSyncPolicy, ArcSyncPolicyCreationError, LockGuard};
use std::alloc::{Layout, alloc, dealloc, handle_alloc_error};
use std::cell::Cell;
use std::fmt::{self, Debug};
use std::marker::PhantomData;
use std::ops::Deref;
use std::ptr::NonNull;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU64, Ordering};

/// Bytes in one pool block. iceoryx2 0.10's per-loan state is 32 bytes, plus our 8-byte count.
pub const BLOCK_BYTES: usize = 128;
/// Blocks in the pool. A process holds one per sample it has loaned and not yet sent (a sample
/// in flight to a reader does not hold one), so a few are in use at a time; the rest is headroom.
pub const BLOCKS: usize = 1024;

/// One pool block, cache-line aligned so two blocks never share a line.
#[repr(C, align(64))]
struct Block([u8; BLOCK_BYTES]);

struct Pool {
    free: ArrayQueue<NonNull<Block>>,
    first: usize,
    end: usize,
}

// The queue holds addresses of blocks owned by the pool's leaked storage; moving those addresses
// between threads is what the queue is for.
unsafe impl Send for Pool {}
unsafe impl Sync for Pool {}

impl Pool {
    fn new() -> Self {
        // The pool lives for the whole process: every pooled pointer may point into it.
        let storage: &'static mut [Block] = Box::leak(
            (0..BLOCKS)
                .map(|_| Block([0; BLOCK_BYTES]))
                .collect::<Vec<_>>()
                .into_boxed_slice(),
        );
        let free = ArrayQueue::new(BLOCKS);
        for block in storage.iter_mut() {
            // Capacity is BLOCKS, so this never fails.
            let _ = free.push(NonNull::from(block));
        }
        let first = storage.as_ptr() as usize;
        Self {
            free,
            first,
            end: first + BLOCKS * size_of::<Block>(),
        }
    }

    fn owns(&self, address: usize) -> bool {
        (self.first..self.end).contains(&address)
    }
}

static POOL: OnceLock<Pool> = OnceLock::new();
static POOLED: AtomicU64 = AtomicU64::new(0);
static HEAP_FALLBACKS: AtomicU64 = AtomicU64::new(0);

fn pool() -> &'static Pool {
    POOL.get_or_init(Pool::new)
}

/// Reserves the pool. [`crate::Ipc::new`] calls it, so that the pool's one allocation happens
/// when a process opens its node, never in the first turn of a loop.
pub fn reserve() {
    pool();
}

/// How the loan bookkeeping of this process was served so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PoolStats {
    /// Values placed in a pool block.
    pub pooled: u64,
    /// Values placed on the heap: too big for a block (port state, once per port) or the pool was
    /// empty.
    pub heap_fallbacks: u64,
    /// Blocks free right now.
    pub free_blocks: usize,
}

pub fn stats() -> PoolStats {
    PoolStats {
        pooled: POOLED.load(Ordering::Relaxed),
        heap_fallbacks: HEAP_FALLBACKS.load(Ordering::Relaxed),
        free_blocks: pool().free.len(),
    }
}

struct Shared<T> {
    count: Cell<usize>,
    value: T,
}

/// `Rc<T>` with its storage in the pool where it fits. Single-threaded like the `Rc` it replaces:
/// it is neither `Send` nor `Sync`.
pub struct PooledRc<T> {
    shared: NonNull<Shared<T>>,
    _not_send: PhantomData<std::rc::Rc<T>>,
}

impl<T> PooledRc<T> {
    fn fits_block() -> bool {
        let layout = Layout::new::<Shared<T>>();
        layout.size() <= BLOCK_BYTES && layout.align() <= align_of::<Block>()
    }

    fn new_value(value: T) -> Self {
        let shared = Shared {
            count: Cell::new(1),
            value,
        };
        let block = if Self::fits_block() {
            pool().free.pop()
        } else {
            None
        };
        let place = match block {
            Some(block) => {
                POOLED.fetch_add(1, Ordering::Relaxed);
                block.cast::<Shared<T>>()
            }
            None => {
                HEAP_FALLBACKS.fetch_add(1, Ordering::Relaxed);
                let layout = Layout::new::<Shared<T>>();
                // Shared<T> holds a count, so its size is never zero.
                match NonNull::new(unsafe { alloc(layout) }.cast::<Shared<T>>()) {
                    Some(place) => place,
                    None => handle_alloc_error(layout),
                }
            }
        };
        // The place is fresh, sized and aligned for Shared<T>, and owned by nobody else.
        unsafe { place.as_ptr().write(shared) };
        Self {
            shared: place,
            _not_send: PhantomData,
        }
    }

    fn shared(&self) -> &Shared<T> {
        // Valid while any PooledRc to it exists, and self is one.
        unsafe { self.shared.as_ref() }
    }

    /// Frees the storage of a value already dropped or abandoned.
    unsafe fn release_storage(place: NonNull<Shared<T>>) {
        let pool = pool();
        if pool.owns(place.as_ptr() as usize) {
            // Capacity equals the number of blocks, so a returned block always fits.
            let _ = pool.free.push(place.cast::<Block>());
        } else {
            unsafe { dealloc(place.as_ptr().cast(), Layout::new::<Shared<T>>()) };
        }
    }
}

impl<T> Clone for PooledRc<T> {
    fn clone(&self) -> Self {
        let count = &self.shared().count;
        count.set(count.get() + 1);
        Self {
            shared: self.shared,
            _not_send: PhantomData,
        }
    }
}

impl<T> Drop for PooledRc<T> {
    fn drop(&mut self) {
        let count = &self.shared().count;
        let left = count.get() - 1;
        count.set(left);
        if left == 0 {
            // The last reference: drop the value, then give its storage back.
            unsafe {
                std::ptr::drop_in_place(&raw mut (*self.shared.as_ptr()).value);
                Self::release_storage(self.shared);
            }
        }
    }
}

impl<T> Deref for PooledRc<T> {
    type Target = T;
    fn deref(&self) -> &T {
        &self.shared().value
    }
}

impl<T: Debug> Debug for PooledRc<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_tuple("PooledRc")
            .field(&self.shared().value)
            .finish()
    }
}

impl<T: Send + Abandonable> Abandonable for PooledRc<T> {
    /// As the stock policy does: the last reference abandons the value (its storage is not
    /// reused); any other reference is just dropped.
    unsafe fn abandon_in_place(this: NonNull<Self>) {
        let this = unsafe { &mut *this.as_ptr() };
        if this.shared().count.get() == 1 {
            unsafe { T::abandon_in_place(NonNull::from(&mut (*this.shared.as_ptr()).value)) };
        } else {
            unsafe { std::ptr::drop_in_place(this) };
        }
    }
}

/// Access to the value, as the stock policy's guard gives: single-threaded, nothing to lock.
pub struct Guard<'parent, T>(&'parent T);

impl<T> Deref for Guard<'_, T> {
    type Target = T;
    fn deref(&self) -> &T {
        self.0
    }
}

impl<'parent, T: Send + Abandonable> LockGuard<'parent, T> for Guard<'parent, T> {}

impl<T: Send + Debug + Abandonable> ArcSyncPolicy<T> for PooledRc<T> {
    type LockGuard<'parent>
        = Guard<'parent, T>
    where
        Self: 'parent,
        T: 'parent;

    fn new(value: T) -> Result<Self, ArcSyncPolicyCreationError> {
        Ok(Self::new_value(value))
    }

    fn lock(&self) -> Self::LockGuard<'_> {
        Guard(&self.shared().value)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::rc::Rc;

    /// Counts its drops, so a test can see the value dropped exactly once.
    #[derive(Debug)]
    struct DropCounter(Rc<Cell<usize>>);
    impl Drop for DropCounter {
        fn drop(&mut self) {
            self.0.set(self.0.get() + 1);
        }
    }

    #[test]
    fn the_value_drops_once_after_the_last_clone_and_its_block_returns() {
        reserve();
        let drops = Rc::new(Cell::new(0));
        let first = PooledRc::new_value(DropCounter(drops.clone()));
        assert!(pool().owns(first.shared.as_ptr() as usize));
        let second = first.clone();
        drop(first);
        assert_eq!(drops.get(), 0);
        let block = second.shared.as_ptr() as usize;
        drop(second);
        assert_eq!(drops.get(), 1);
        // The freed block is back in the queue: drain it and find it.
        let mut found = false;
        let mut taken = Vec::new();
        while let Some(b) = pool().free.pop() {
            found |= b.as_ptr() as usize == block;
            taken.push(b);
        }
        for b in taken {
            pool().free.push(b).unwrap();
        }
        assert!(found, "the block did not return to the pool");
    }

    #[test]
    fn a_value_too_big_for_a_block_lives_on_the_heap() {
        let big = PooledRc::new_value([7u8; BLOCK_BYTES * 2]);
        assert!(!pool().owns(big.shared.as_ptr() as usize));
        assert_eq!(big[BLOCK_BYTES + 1], 7);
    }
}
