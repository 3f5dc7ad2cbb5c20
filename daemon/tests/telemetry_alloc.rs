//! The real-time side of the recorder allocates nothing: a counting global allocator watches the
//! pushing thread while it queues rows and events (and while the queue is full).

// A global allocator cannot be written without `unsafe`; it only forwards to `System`.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::time::{Duration, UNIX_EPOCH};

use clampd::telemetry::{
    Event, EventLabel, Metadata, PushOutcome, Recorder, RecorderConfig, Schema, Source,
};

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

// Every call forwards to the system allocator; allocations bump a thread-local counter.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> u64 {
    ALLOCATIONS.with(Cell::get)
}

#[test]
fn pushing_rows_and_events_allocates_nothing_even_when_the_queue_is_full() {
    let dir = std::env::temp_dir().join(format!("clampd-telemetry-alloc-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let schema = Schema::clampd(true);
    let width = schema.len();
    let config = RecorderConfig {
        dir: dir.clone(),
        queue_rows: 64,
        ..RecorderConfig::default()
    };
    let (recorder, mut producer) = Recorder::spawn(config, schema).expect("spawn");
    recorder
        .start(Metadata::new(
            Source::Sim,
            "alloc",
            1000.0,
            UNIX_EPOCH + Duration::from_secs(1_797_245_766),
        ))
        .expect("start");
    let mut row = vec![0.0; width];
    let label = EventLabel::new("push box x").expect("label");
    let (mut queued, mut dropped) = (0, 0);
    let before = allocations();
    for k in 0..5000u64 {
        row[0] = k as f64 * 1e-3;
        row[2] = (k as f64).sin();
        match producer.push_row(&row) {
            Ok(PushOutcome::Queued) => queued += 1,
            Ok(PushOutcome::Dropped) => dropped += 1,
            _ => break,
        }
        if k.is_multiple_of(1000) {
            let event = Event::checked(row[0], Some(row[0] + 0.5), label);
            if let Ok(e) = event {
                producer.push_event(e);
            }
        }
    }
    let during = allocations() - before;
    assert_eq!(
        during, 0,
        "the real-time push path allocated {during} times"
    );
    assert_eq!(queued + dropped, 5000, "every push is queued or dropped");
    let summary = recorder.stop().expect("stop");
    assert_eq!(summary.rows_written, queued);
    let _ = std::fs::remove_dir_all(&dir);
}
