"""The GPU path of benchmarks/bench_model.py run on CPU with a tiny network: the bf16 autocast step against the eager
fp32 one, torch.compile's step against the eager one (the spatial attention's data-dependent sample count
included), the timing functions on the compiled model, and the training-step statistics."""

from __future__ import annotations

import copy
import importlib.util
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from united.model import UniTeD

BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_model.py"
spec = importlib.util.spec_from_file_location("bench_model", BENCH)
bm = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bm)

HW = (32, 64)
TINY = {"num_views": 2, "num_blocks": 1}  # the cpu network with 2 cameras and 1 block
CPU = torch.device("cpu")


def flat(step_out) -> torch.Tensor:
    """Every head output of every block and the final tokens of one `decode_pass`, as one fp32 vector."""
    blocks, tokens = step_out
    heads = [v for block in blocks for task in block.values() for v in task.values() if torch.is_tensor(v)]
    return torch.cat([t.float().flatten() for t in heads + list(tokens.values())])


@pytest.fixture(scope="module")
def rig():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    with torch._dynamo.config.patch(capture_dynamic_output_shape_ops=False):  # undoes `configure_compile` after
        yield bm.Rig(UniTeD, HW, "cpu", CPU, **TINY)
    torch._dynamo.reset()
    torch.set_num_threads(threads)


def relative_error(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).norm() / b.norm())


def test_bf16_autocast_step_is_the_fp32_step_within_bf16_precision(rig):
    with torch.inference_mode():
        fp32 = flat(rig.eager_step())
        with bm.autocast(CPU, torch.bfloat16):
            bf16 = flat(rig.eager_step())
        with bm.autocast(CPU, torch.float32):  # float32: autocast off, the same computation
            off = flat(rig.eager_step())
    assert torch.equal(off, fp32)
    error = relative_error(bf16, fp32)
    assert 0 < error < 2e-2  # bf16 keeps 8 bits of mantissa (2^-8 = 4e-3 per rounding)


@pytest.mark.slow  # Inductor's first compile: ~100 CPU-s
def test_compiled_step_and_predict_give_the_eager_outputs(rig):
    with torch.inference_mode():
        eager = flat(rig.eager_step())
        rig.compile(bm.configure_compile(cuda_graphs=False))
        compiled = flat(rig.step())
        assert relative_error(compiled, eager) < 1e-5
        graphs = bm.counters["stats"]["unique_graphs"]
        # predict runs the compiled decode_pass on a new frame: new noisy anchors change the valid-sample count,
        # and neither that nor the frame's memoised camera embeddings compile anything new
        model = rig.model
        generator = torch.Generator().manual_seed(1)
        predicted = model.predict(rig.current, copy.deepcopy(rig.memory), generator=generator)["plan"]["candidates"]
        assert bm.counters["stats"]["unique_graphs"] == graphs
        del model.decode_pass  # back to the class's eager method
        generator = torch.Generator().manual_seed(1)
        reference = model.predict(rig.current, copy.deepcopy(rig.memory), generator=generator)["plan"]["candidates"]
    torch.testing.assert_close(predicted, reference, rtol=1e-4, atol=1e-4)
    assert graphs >= 1 and bm.compile_report().startswith(f"{graphs} graphs, ")


@pytest.mark.slow
def test_timing_functions_run_the_compiled_rig(rig):
    with torch.inference_mode():
        rig.compile(bm.configure_compile(cuda_graphs=False))  # compiled by the test before, or now
        steps = bm.interleaved_ms({"step": rig.step, "eager": rig.eager_step}, warmup=0, repeats=2, device=CPU)
        e2e = bm.end_to_end_ms(rig.model, rig.current, rig.memory, (1, 2), warmup=0, repeats=1, device=CPU)
    del rig.model.decode_pass
    assert [len(t) for t in steps.values()] == [2, 2] and all(t > 0 for ts in steps.values() for t in ts)
    assert set(e2e) == {1, 2} and all(ms > 0 for ms in e2e.values())


@pytest.mark.slow
def test_compiled_bf16_step_is_the_fp32_step_within_bf16_precision(rig):
    with torch.inference_mode():
        fp32 = flat(rig.eager_step())
        # Dynamo's capture and AOT autograd under autocast; the Inductor codegen is the fp32 test's (a minute more)
        rig.compile(bm.configure_compile(cuda_graphs=False), backend="aot_eager")
        with bm.autocast(CPU, torch.bfloat16):
            bf16 = flat(rig.step())
    del rig.model.decode_pass
    assert 0 < relative_error(bf16, fp32) < 2e-2


def test_elapsed_ms_covers_the_call():
    assert bm.elapsed_ms(lambda: time.sleep(0.05), CPU) >= 50


def test_training_step_stats_on_cpu_have_no_peak_memory():
    torch.manual_seed(0)
    anchors = bm.synthetic_anchors(np.random.default_rng(0), bm.anchor_counts("cpu"))
    model = bm.build(UniTeD, "cpu", anchors, image_hw=HW, **TINY)
    before = [p.detach().clone() for p in model.parameters()]
    batch = bm.training_batch(2, 2, model.num_views, HW, CPU)
    stats = bm.train_step_stats(model, batch, torch.bfloat16)
    assert set(stats) == {"ms"} and stats["ms"] > 0
    assert any(not torch.equal(a, p) for a, p in zip(before, model.parameters()))  # AdamW stepped
    assert all(p.dtype == torch.float32 for p in model.parameters())


def test_bad_device_options_are_named():
    with pytest.raises(SystemExit, match="--cuda-graphs needs --device cuda"):
        bm.check_device(bm.parse_args(["--cuda-graphs", "--compile"]))
    if torch.cuda.is_available():
        assert bm.check_device(bm.parse_args(["--device", "cuda"])).type == "cuda"
    else:
        with pytest.raises(SystemExit, match="--device cuda: CUDA is not available"):
            bm.check_device(bm.parse_args(["--device", "cuda"]))
