"""Give an exported SegmentationNet ONNX graph a dynamic width axis (any Ouster mode: 512/1024/2048).

The network is fully convolutional; only the attention's "normalised" scale (softmax weights times the
number of positions H*W) was traced as a constant by older exports (`float(h * w)`), so such a graph
scaled every width by the trace width's H*W. This rewrite replaces each of those constants by the
softmax axis's own runtime size (Shape -> Gather -> Cast), frees the input's and output's width, and
drops the stale intermediate shapes. At the traced width the outputs are bit-identical (the size is
the same number); `forksense export` of a current checkpoint needs none of this (models/network.py keeps
h * w a traced size).

    make_width_dynamic("models/shipped/forksense_edge.onnx", "out.onnx")

Pure: onnx and numpy only (no Zenoh, no torch).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

WIDTH_DIM = "width"


class GraphEditError(ValueError):
    """The graph is not one this rewrite knows how to free (one line naming the file)."""


def _producers(graph: onnx.GraphProto) -> dict[str, onnx.NodeProto]:
    return {out: node for node in graph.node for out in node.output}


def _constant_value(name: str, producers: dict, inits: dict) -> np.ndarray | None:
    if name in inits:
        return numpy_helper.to_array(inits[name])
    node = producers.get(name)
    if node is not None and node.op_type == "Constant" and node.attribute:
        return numpy_helper.to_array(node.attribute[0].t)
    return None


def _scale_muls(graph: onnx.GraphProto) -> list[tuple[onnx.NodeProto, int, onnx.NodeProto]]:
    """(Mul, index of its constant input, Softmax) for each softmax whose weights are scaled by a
    scalar constant after one Reshape: the attention's normalisation."""
    producers = _producers(graph)
    inits = {t.name: t for t in graph.initializer}
    consumers: dict[str, list[onnx.NodeProto]] = {}
    for node in graph.node:
        for name in node.input:
            consumers.setdefault(name, []).append(node)
    found = []
    for soft in (n for n in graph.node if n.op_type == "Softmax"):
        for reshape in consumers.get(soft.output[0], []):
            if reshape.op_type != "Reshape":
                continue
            for mul in consumers.get(reshape.output[0], []):
                if mul.op_type != "Mul":
                    continue
                for k, name in enumerate(mul.input):
                    value = _constant_value(name, producers, inits)
                    if value is not None and value.size == 1 and value.dtype == np.float32:
                        found.append((mul, k, soft))
    return found


def _runtime_size(graph: onnx.GraphProto, soft: onnx.NodeProto, tag: str) -> str:
    """Nodes computing float(size of the softmax input's last axis) at run time; returns its name."""
    axis = next((a.i for a in soft.attribute if a.name == "axis"), -1)
    index = numpy_helper.from_array(np.array(axis, np.int64), f"{tag}_axis")
    graph.initializer.append(index)
    graph.node.extend(
        [
            helper.make_node("Shape", [soft.input[0]], [f"{tag}_shape"], name=f"{tag}_Shape"),
            helper.make_node(
                "Gather", [f"{tag}_shape", index.name], [f"{tag}_n"], name=f"{tag}_Gather", axis=0
            ),
            helper.make_node("Cast", [f"{tag}_n"], [f"{tag}_nf"], name=f"{tag}_Cast", to=TensorProto.FLOAT),
        ]
    )
    return f"{tag}_nf"


def _free_width(value_info: onnx.ValueInfoProto) -> None:
    dims = value_info.type.tensor_type.shape.dim
    if len(dims) == 4:
        dims[3].ClearField("dim_value")
        dims[3].dim_param = WIDTH_DIM


def _drop_unused_constants(graph: onnx.GraphProto) -> None:
    used = {name for node in graph.node for name in node.input} | {o.name for o in graph.output}
    keep = [n for n in graph.node if n.op_type != "Constant" or any(o in used for o in n.output)]
    del graph.node[:]
    graph.node.extend(keep)


def _topological(graph: onnx.GraphProto) -> None:
    """Reorder the nodes so each comes after what it reads (the new size nodes were appended)."""
    known = {i.name for i in graph.input} | {t.name for t in graph.initializer} | {""}
    pending, ordered = list(graph.node), []
    while pending:
        ready = [n for n in pending if all(i in known for i in n.input)]
        if not ready:
            raise GraphEditError("graph has a cycle or an undefined input")
        for n in ready:
            ordered.append(n)
            known.update(n.output)
        pending = [n for n in pending if n not in ready]
    del graph.node[:]
    graph.node.extend(ordered)


def make_width_dynamic(src: str | Path, dst: str | Path) -> int:
    """Write `src` with a dynamic width axis to `dst`; returns how many scale constants were replaced."""
    model = onnx.load(str(src))
    graph = model.graph
    if len(graph.input) != 1 or len(graph.output) != 1:
        raise GraphEditError(f"{src}: expected one input and one output")
    muls = _scale_muls(graph)
    for k, (mul, index, soft) in enumerate(muls):
        mul.input[index] = _runtime_size(graph, soft, f"fk_dynw_{k}")
    _free_width(graph.input[0])
    _free_width(graph.output[0])
    del graph.value_info[:]  # shapes inferred at the trace width no longer hold
    _drop_unused_constants(graph)
    _topological(graph)
    onnx.checker.check_model(model)
    Path(dst).parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(dst))
    return len(muls)


def update_card(onnx_path: str | Path, widths: tuple[int, ...]) -> Path:
    """The card beside `onnx_path` with the accepted widths and the rewritten file's sha256."""
    from forksense.contracts.modelcard import InputSpec, ModelCard, card_path, file_sha256

    path = card_path(onnx_path)
    card = ModelCard.load(path)
    spec = InputSpec.model_validate({**card.input.model_dump(), "widths": tuple(sorted(set(widths)))})
    note = "; width axis made dynamic by models/dynamic_width.py"
    notes = card.notes if note in card.notes else card.notes + note
    card.model_copy(update={"input": spec, "onnx_sha256": file_sha256(onnx_path), "notes": notes}).save(path)
    return path


def main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="python -m models.dynamic_width", description=__doc__.splitlines()[0])
    p.add_argument("model", type=Path, help="an exported .onnx with its .card.json beside it")
    p.add_argument("--widths", default="512,1024,2048", help="widths to put on the card")
    args = p.parse_args(argv)
    widths = tuple(int(w) for w in args.widths.split(","))
    n = make_width_dynamic(args.model, args.model)
    card = update_card(args.model, widths)
    print(f"{args.model}: {n} attention scales now follow the width; {card} takes widths {list(widths)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
