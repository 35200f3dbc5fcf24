//! Data-parallel loops for the centralised parts (newton's KKT evaluations, robot by
//! robot): independent pieces of work split into contiguous chunks over scoped threads. Each piece runs the same code as it would sequentially, on its own data, so
//! the results do not depend on the number of threads.

/// `f(k, &mut items[k])` for every item, in order, the items split into at most `threads`
/// contiguous chunks of equal size (the calling thread runs the first). Sequential with
/// one thread or one item. Returns the results in the items' order.
pub fn map_mut<T: Send, R: Send>(
    items: &mut [T],
    threads: usize,
    f: impl Fn(usize, &mut T) -> R + Sync,
) -> Vec<R> {
    let chunks = threads.min(items.len());
    if chunks <= 1 {
        return items.iter_mut().enumerate().map(|(k, t)| f(k, t)).collect();
    }
    let per = items.len().div_ceil(chunks);
    let f = &f;
    let run = move |first: usize, chunk: &mut [T]| -> Vec<R> {
        chunk
            .iter_mut()
            .enumerate()
            .map(|(k, t)| f(first + k, t))
            .collect()
    };
    std::thread::scope(|scope| {
        let mut parts = items.chunks_mut(per).enumerate();
        let (_, head) = parts.next().expect("at least two chunks");
        let handles: Vec<_> = parts
            .map(|(c, chunk)| scope.spawn(move || run(c * per, chunk)))
            .collect();
        let mut out = run(0, head);
        for h in handles {
            out.extend(h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)));
        }
        out
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_item_is_mapped_once_in_order_for_any_number_of_threads() {
        for threads in [1, 2, 3, 8] {
            for len in [0, 1, 2, 5, 9] {
                let mut items: Vec<usize> = (0..len).collect();
                let out = map_mut(&mut items, threads, |k, v| {
                    assert_eq!(k, *v);
                    *v += 100;
                    k * 2
                });
                assert_eq!(out, (0..len).map(|k| k * 2).collect::<Vec<_>>());
                assert_eq!(items, (100..100 + len).collect::<Vec<_>>());
            }
        }
    }
}
