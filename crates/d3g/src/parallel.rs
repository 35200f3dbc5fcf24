//! Data-parallel loops for the centralised parts (newton's KKT evaluations robot by robot,
//! `direct`'s groups of columns): independent pieces of work split into contiguous chunks.
//! Each piece runs the same code as it would sequentially, on its own data, so the results
//! do not depend on the number of threads. The chunks run on rayon's kept pool: a scoped
//! thread per call costs about 65 µs to start and join here, a pool's job about 20 µs, and
//! a quad6 learning iteration makes four such calls.

/// `f(k, &mut items[k])` for every item, in order, the items split into at most `threads`
/// contiguous chunks of equal size (the calling thread runs the first, the pool the
/// others). Sequential with one thread or one item. Returns the results in the items'
/// order.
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
    let mut parts = items.chunks_mut(per);
    let head = parts.next().expect("at least two chunks");
    let mut rest: Vec<Vec<R>> = Vec::new();
    rest.resize_with(parts.len(), Vec::new);
    let mut out = Vec::new();
    rayon::in_place_scope(|scope| {
        for (c, (chunk, slot)) in parts.zip(rest.iter_mut()).enumerate() {
            scope.spawn(move |_| *slot = run((c + 1) * per, chunk));
        }
        out = run(0, head);
    });
    for part in rest {
        out.extend(part);
    }
    out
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
