"""The bounded LRU memory and content keys, against hand-worked sequences."""

import torch

from catpose.cache import BoundedCache, content_key


def test_least_recently_used_entries_go_first_by_weight():
    cache = BoundedCache(10, weight=len)
    cache.put("a", "xxxx")  # 4
    cache.put("b", "xxx")  # 7
    cache.put("c", "xx")  # 9
    assert cache.get("a") == "xxxx"  # a is now the most recent: order b, c, a
    cache.put("d", "xxx")  # 12 > 10: b goes (9)
    assert "b" not in cache and cache.get("b") is None
    assert [k for k in ("a", "c", "d") if k in cache] == ["a", "c", "d"]
    assert cache.total == 9 and len(cache) == 3
    cache.put("c", "xxxxxx")  # replaced: 4 + 6 + 3 = 13 -> a goes, then 9
    assert "a" not in cache and cache.total == 9
    cache.put("e", "x" * 25)  # heavier than the capacity alone: kept, the rest dropped
    assert len(cache) == 1 and cache.get("e") and cache.total == 25
    cache.clear()
    assert len(cache) == 0 and cache.total == 0


def test_entries_count_when_no_weight_is_given():
    cache = BoundedCache(2)
    for key in range(5):
        cache.put(key, key * 10)
    assert len(cache) == 2 and cache.get(3) == 30 and cache.get(4) == 40


def test_content_keys_follow_values_shape_and_dtype_not_layout():
    x = torch.arange(12, dtype=torch.float32).reshape(3, 4)
    assert content_key(x) == content_key(x.clone())
    assert content_key(x.t()) == content_key(x.t().contiguous())  # layout does not matter
    assert content_key(x.t()) != content_key(x)  # values in another order do
    assert content_key(x) != content_key(x.reshape(4, 3))
    assert content_key(x) != content_key(x.double())
    y = x.clone()
    y[1, 2] += 1e-6
    assert content_key(y) != content_key(x)
