"""eval/bench_pipeline.py's trace reading: self times of nested events, kinds of thunks."""

from __future__ import annotations

import pathlib

import jax
import jax.numpy as jnp
import pytest

from repo_scripts import load_script

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def mod():
    return load_script("eval/bench_pipeline.py")


def test_self_time_is_the_duration_less_the_nested_events(mod):
    # a [0, 100) holds b [10, 40) (which holds c [20, 30)) and d [50, 60); e stands alone;
    # a second event named b, [70, 75) inside a, adds to b's total.
    events = [("a", 0, 100), ("b", 10, 30), ("c", 20, 10), ("d", 50, 10), ("b", 70, 5), ("e", 200, 10)]
    got = mod.thunk_self_times(events[::-1])  # the order given does not matter
    assert got == {"a": 100 - 30 - 10 - 5, "b": 30 - 10 + 5, "c": 10, "d": 10, "e": 10}
    assert sum(got.values()) == 100 + 10  # the union of the intervals


def test_thunk_kinds(mod):
    assert mod.thunk_kind("ynn_fusion.106") == "convolutions"
    assert mod.thunk_kind("convolution.3") == "convolutions"
    assert mod.thunk_kind("dot_general.2") == "matrix products"
    assert mod.thunk_kind("bitcast_gather_fusion.1") == "gathers and scatters"
    assert mod.thunk_kind("transpose_copy_fusion") == "layout copies"
    assert mod.thunk_kind("copy.26") == "layout copies"
    assert mod.thunk_kind("ThunkExecutor::Execute (wait for completion)").startswith("waiting")
    assert mod.thunk_kind("$<unknown> imdecode").startswith("host")
    assert mod.thunk_kind("multiply_add_fusion.3") == "other fused loops and thunks"


def test_a_traced_convolution_is_read_as_convolutions(mod, tmp_path):
    # channels last, as XLA:CPU's convolutions want them: in NCHW the program also
    # transposes (a quarter of the convolutions' time), and on a loaded machine the
    # layout copies could come out on top
    conv = lambda x, w: jax.lax.conv_general_dilated(x, w, (1, 1), "SAME", dimension_numbers=("NHWC", "HWIO", "NHWC"))  # noqa: E731
    f = jax.jit(lambda x, w: jax.nn.relu(conv(x, w)))
    x, w = jnp.ones((4, 24, 80, 48)), jnp.full((3, 3, 48, 48), 0.01)
    f(x, w).block_until_ready()
    with jax.profiler.trace(str(tmp_path)):
        for _ in range(5):
            f(x, w).block_until_ready()
    kinds = mod.kind_times(mod.trace_self_times(next(tmp_path.rglob("*.xplane.pb"))))
    xla = {k: v for k, v in kinds.items() if not k.startswith(("waiting", "host"))}
    assert max(xla, key=xla.get) == "convolutions" and xla["convolutions"] > 0


def test_scope_part_reads_the_steps_named_scopes(mod):
    assert mod.scope_part("jit(_keyframe_half)/cond/branch_1_fun/keyframe/update/conv_general_dilated") == "keyframe/update"
    assert mod.scope_part("jit(decide)/tracking/ba/while/body/dot_general") == "tracking/ba"
    assert mod.scope_part("jit(decide)/encoder/conv_general_dilated") == "encoder"
    assert mod.scope_part("jit(decide)/tracking/mul") == "tracking"
    assert mod.scope_part("jit(decide)/update/add") == "other"  # a part outside a stage



# An optimised module in XLA:CPU's dump format, cut down from the shipped step's: the
# fusion that holds a gate convolution lost its metadata, inside and out.
_DUMP = """HloModule jit__keyframe_half, entry_computation_layout={()->f32[7,24,80,48]{3,2,1,0}}

%fused_computation.5 (param_0.1: f32[7,24,80,64]) -> f32[7,24,80,96] {
  %param_0.1 = f32[7,24,80,64]{3,2,1,0} parameter(0)
  ROOT %concatenate.2 = f32[7,24,80,96]{3,2,1,0} concatenate(%param_0.1, %param_0.1), dimensions={3}, metadata={op_name="jit(_keyframe_half)/keyframe/update/concatenate" stack_frame_id=3}
}

%fused_computation.121 (param_0.170: f32[7,24,80,96], param_1.237: f32[3,3,96,48]) -> f32[7,24,80,48] {
  %param_0.170 = f32[7,24,80,96]{3,2,1,0} parameter(0)
  %param_1.237 = f32[3,3,96,48]{3,2,1,0} parameter(1)
  ROOT %convolution.137 = f32[7,24,80,48]{3,2,1,0} convolution(%param_0.170, %param_1.237), window={size=3x3 pad=1_1x1_1}, dim_labels=b01f_01io->b01f
}

%fused_computation.7 (param_0.9: f32[3,3,96,48]) -> f32[3,3,96,48] {
  %param_0.9 = f32[3,3,96,48]{3,2,1,0} parameter(0)
  ROOT %copy.3 = f32[3,3,96,48]{1,0,3,2} copy(%param_0.9), metadata={op_name="jit(_keyframe_half)/encoder/transpose" stack_frame_id=9}
}

ENTRY %main.9 (Arg_0.1: f32[7,24,80,64], Arg_1.2: f32[3,3,96,48]) -> f32[7,24,80,48] {
  %Arg_0.1 = f32[7,24,80,64]{3,2,1,0} parameter(0)
  %Arg_1.2 = f32[3,3,96,48]{3,2,1,0} parameter(1)
  %copy_concatenate_fusion.2 = f32[7,24,80,96]{3,2,1,0} fusion(%Arg_0.1), kind=kLoop, calls=%fused_computation.5
  %transpose_copy_fusion.116 = f32[3,3,96,48]{3,2,1,0} fusion(%Arg_1.2), kind=kLoop, calls=%fused_computation.7
  %ynn_fusion.121 = f32[7,24,80,48]{3,2,1,0} fusion(%copy_concatenate_fusion.2, %transpose_copy_fusion.116), kind=kCustom, calls=%fused_computation.121, backend_config={"fusion_config":{"kind":"__ynn_fusion"}}
  %tanh.4 = f32[7,24,80,48]{3,2,1,0} tanh(%ynn_fusion.121)
  ROOT %add.5 = f32[7,24,80,48]{3,2,1,0} add(%tanh.4, %tanh.4), metadata={op_name="jit(_keyframe_half)/keyframe/ba/add" stack_frame_id=4}
}
"""


def test_instructions_without_metadata_take_their_inputs_part(mod, tmp_path):
    (tmp_path / "module_0266.jit__keyframe_half.cpu_after_optimizations.txt").write_text(_DUMP)
    parts = mod.hlo_parts(tmp_path)
    got = {k[1]: v for k, v in parts.items() if k[0] == "jit__keyframe_half"}
    # own metadata first; a fusion without: what its computation names, else its first
    # operand's part (the gate convolution reads the update's concatenated input, not the
    # encoder's weight copy); an unfused instruction without: its operand's
    assert got["add.5"] == "keyframe/ba"
    assert got["copy_concatenate_fusion.2"] == "keyframe/update"
    assert got["transpose_copy_fusion.116"] == "encoder"
    assert got["ynn_fusion.121"] == "keyframe/update"
    assert got["tanh.4"] == "keyframe/update"
    assert "Arg_0.1" not in got  # a parameter consumes nothing: no part

_SCOPED = """
import pathlib, sys
import jax, jax.numpy as jnp
sys.path.insert(0, sys.argv[2] + "/tests")
from repo_scripts import load_script
b = load_script("eval/bench_pipeline.py")
out = pathlib.Path(sys.argv[1])

@jax.jit
def f(x, w):
    with jax.named_scope("encoder"):
        x = x * 0.5 + 0.1
    with jax.named_scope("keyframe"), jax.named_scope("update"):
        for _ in range(4):
            x = jnp.tanh(jax.lax.conv_general_dilated(x, w, (1, 1), "SAME"))
    return x

x, w = jnp.ones((4, 48, 24, 80)), jnp.full((48, 48, 3, 3), 0.01)
f(x, w).block_until_ready()
with jax.profiler.trace(str(out / "trace")):
    for _ in range(3):
        f(x, w).block_until_ready()
parts = b.kind_times(b.trace_self_times(next(out.rglob("*.xplane.pb"))), b.hlo_parts(out / "hlo"))
xla = {k: v for k, v in parts.items() if not k.startswith(("waiting", "host"))}
print(max(xla, key=xla.get), xla.get("keyframe/update", 0.0) / sum(xla.values()))
"""


def test_the_trace_attributes_thunks_to_the_named_scopes(tmp_path):
    # XLA reads its dump flag when the backend starts: a fresh process
    import os
    import subprocess
    import sys

    script = tmp_path / "scoped.py"
    script.write_text(_SCOPED)
    env = dict(os.environ, XLA_FLAGS=f"--xla_dump_to={tmp_path / 'hlo'} --xla_dump_hlo_as_text", JAXLOC_COMPILE_CACHE="0")
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    out = subprocess.run([sys.executable, str(script), str(tmp_path), str(ROOT)], env=env, capture_output=True, text=True, check=True)
    part, share = out.stdout.split()
    assert part == "keyframe/update" and float(share) > 0.8, out.stdout
