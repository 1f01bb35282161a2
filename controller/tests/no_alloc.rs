//! The control tick allocates nothing (style habit 13): controller update, safety-wrapped
//! simulated plant, scripted gate and the CSV tick log, counted by a global allocator on this
//! thread only.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

use gazegate_controller::{Exoskeleton, GateSource, SimSetup, write_tick_fields};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.with(|c| c.get()) {
            ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.with(|c| c.get()) {
            ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn a_whole_stooping_task_of_ticks_allocates_nothing() {
    let setup = SimSetup::default();
    let (mut controller, mut plant) = setup.rig().unwrap();
    let (params, task) = (&setup.params, &setup.task);
    let mut gate = task.gate();
    let mut log = csv::Writer::from_writer(std::io::sink());
    let dt = params.dt_s();
    let ticks = (task.events().end_s / dt) as usize;
    COUNTING.with(|c| c.set(true));
    for k in 0..ticks {
        let t = k as f64 * dt;
        let sensors = plant.read(t).unwrap();
        let sample = gate.sample(t);
        let applied = plant.applied_torque_nm();
        let (tick, command) = controller.update(t, &sensors, &sample, applied, dt);
        plant.command(command, t).unwrap();
        write_tick_fields(&mut log, &tick, plant.applied_torque_nm()).unwrap();
        log.write_record(None::<&[u8]>).unwrap();
    }
    COUNTING.with(|c| c.set(false));
    assert_eq!(
        ALLOCATIONS.load(Ordering::SeqCst),
        0,
        "allocations during {ticks} ticks"
    );
    assert_eq!(
        controller.state(),
        gazegate_controller::State::StandNoBox,
        "the task went round the FSM"
    );
}
