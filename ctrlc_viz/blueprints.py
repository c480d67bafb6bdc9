"""The default layouts the two Rerun apps send, so that a user never drags panels around.

Image views keep fixed ``VisualBounds2D``: the image plus a margin (``rerun_log.view_bounds``),
so far vanishing points (clamped into the margin, labelled with their true coordinates) never
shrink the image to a dot.
"""

from __future__ import annotations

from collections.abc import Sequence

import rerun as rr
import rerun.blueprint as rrb

from . import rerun_paths as P
from .rerun_log import view_bounds

HORIZON_ERROR = "horizon_error"  # the one unitless error (fraction of the image height)


def image_bounds(width: int, height: int) -> rrb.VisualBounds2D:
    x0, y0, x1, y1 = view_bounds(width, height)
    return rrb.VisualBounds2D(x_range=[x0, x1], y_range=[y0, y1])


def image_view(name: str, width: int | None, height: int | None, *extra: str, everything: bool = False, far: bool = True,
               origin: str = P.IMAGE) -> rrb.Spatial2DView:
    """A 2D view of ``origin`` (default ``image``) showing the image and the ``extra`` entities
    (their subtrees), or all of ``origin/**`` with ``everything``; with fixed bounds (image plus
    margin) when it may show far points (``far``, and the size is known), else fitted."""
    contents = "$origin/**" if everything else ["+ $origin"] + [f"+ {e}/**" for e in extra]
    bounds = image_bounds(width, height) if far and width and height else None
    return rrb.Spatial2DView(name=name, origin=origin, contents=contents, visual_bounds=bounds)


def label_stepper_blueprint(width: int, height: int, dataset: bool = False) -> rrb.Blueprint:
    """The stage overlays on the image (left); the stage's text, the Gaussian sphere and, over a
    dataset, the pseudo-VP errors (right). The ``stage`` timeline selected; over a dataset the
    ``frame`` one, so that the error plot runs over the images and each image shows its final
    labels (its stages: the ``stage`` timeline)."""
    right = [rrb.TextDocumentView(name="stage", origin=P.TEXT),
             rrb.Spatial3DView(name="Gaussian sphere (camera frame)", origin=P.SPHERE)]
    if dataset:
        right.append(rrb.TimeSeriesView(name="pseudo VP vs true VP (deg)", origin=P.METRICS))
    return rrb.Blueprint(
        rrb.Horizontal(image_view("image: label generation (§3.3)", width, height, everything=True),
                       rrb.Vertical(*right, row_shares=[3, 2] + ([2] if dataset else [])), column_shares=[3, 2]),
        rrb.TimePanel(timeline=P.FRAME if dataset else P.STAGE, expanded=True),
        rrb.SelectionPanel(state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
    )


def attention_inspector_blueprint(width: int, height: int, queries: Sequence[str], num_heads: int,
                                  top_k: int) -> rrb.Blueprint:
    """Tabs of image views (head-averaged cross-attention per query beside the attention tensor,
    each query's heads, the top-k line tokens, query -> line self-attention, line scores), with
    the text panel and the per-layer errors beside them; the ``layer`` timeline selected."""
    scale = (P.COLOUR_SCALE, P.COLOUR_SCALE_LABELS)  # the inferno bar under the image, in every view coloured by it

    def geometry(*extra):
        return (*extra, *scale, P.HORIZON, P.ZENITH)

    tensor = rrb.TensorView(name="cross-attention tensor (head, query, y, x)", origin=P.CROSS_TENSOR,
                            slice_selection=rrb.TensorSliceSelection(width=3, height=2, indices=[
                                rr.TensorDimensionIndexSelection(dimension=0, index=0),
                                rr.TensorDimensionIndexSelection(dimension=1, index=0)], slider=[0, 1]),
                            scalar_mapping=rrb.TensorScalarMapping(colormap="inferno", mag_filter="nearest"))
    tabs = [
        rrb.Grid(*[image_view(f"{q}: cross-attention (head mean)", width, height, *geometry(P.attention_path(q)))
                   for q in queries], tensor, name="cross-attention"),
    ]
    for q in queries:
        tabs.append(rrb.Grid(*[image_view(f"{q}: head {h}", width, height, P.attention_path(q, h), *scale, far=False)
                               for h in range(num_heads)], name=f"{q} heads"))
    tabs += [
        rrb.Grid(*[image_view(f"line token rank {r + 1}", width, height, P.line_attention_path(r),
                              P.LINE_TOKENS, *scale, far=False)
                   for r in range(top_k)], name="top-k line tokens"),
        rrb.Grid(*[image_view(f"{q} → line tokens (self-attention)", width, height, P.self_attention_path(q), P.TOKEN_OUTLINE,
                              *scale, far=False) for q in queries], name="query → lines"),
        rrb.Horizontal(image_view("vertical line score", width, height, P.score_path("vertical"), *geometry(P.TOKEN_OUTLINE)),
                       image_view("horizontal line score", width, height, P.score_path("horizontal"), *geometry(P.TOKEN_OUTLINE)),
                       name="line scores"),
    ]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Tabs(*tabs, active_tab=0),
            rrb.Vertical(rrb.TextDocumentView(name="layer", origin=P.TEXT),
                         # one unit per plot: angles in degrees, the horizon error as a fraction of the height;
                         # no legend over the curves: the text panel names their colours (colors.ERROR_SERIES)
                         rrb.TimeSeriesView(name="angle errors per decoder layer (°)", origin=P.METRICS,
                                            contents=["+ $origin/**", f"- $origin/{HORIZON_ERROR}"],
                                            plot_legend=rrb.PlotLegend(visible=False)),
                         rrb.TimeSeriesView(name="horizon error per decoder layer (/ image height)", origin=P.METRICS,
                                            contents=[f"+ $origin/{HORIZON_ERROR}"], plot_legend=rrb.PlotLegend(visible=False)),
                         row_shares=[3.2, 1.6, 1.0]),
            column_shares=[3, 1.3],
        ),
        rrb.TimePanel(timeline=P.LAYER, expanded=True),
        rrb.SelectionPanel(state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
    )


PAPER_TERMS = ("loss_zvp", "loss_fovy", "loss_hl", "loss_vline_ce", "loss_hline_ce")  # the five losses of every decoder layer


def training_blueprint(num_samples: int, sample_names: Sequence[str] = (), terms: Sequence[str] = PAPER_TERMS) -> rrb.Blueprint:
    """The training monitor (``ctrlc train --rerun``): the loss (final layer), one plot per loss
    term over the decoder layers, the learning rates and speed, and the validation metrics in one
    unit per plot (left); a grid of the ``num_samples`` preview images with GT and predicted
    horizon and zenith and the line classes, under it the legend and the samples' errors (right);
    the ``step`` timeline selected. No plot shows a legend over its curves: the legend panel names
    the colours (``rerun_train.legend_text``). Fitted image bounds: the far zenith markers are
    clamped into the image plus a margin, which bounds the fit."""
    names = list(sample_names) + [f"sample {k}" for k in range(len(sample_names), num_samples)]
    hidden = rrb.PlotLegend(visible=False)

    def plot(name, origin, contents=None):
        return rrb.TimeSeriesView(name=name, origin=origin, contents=contents or ["+ $origin/**"], plot_legend=hidden)

    scalars = rrb.Vertical(
        plot("loss (final layer)", P.TRAIN_LOSS),
        rrb.Grid(*[plot(term.removeprefix("loss_"), f"{P.TRAIN_LAYERS}/{term}") for term in terms],  # per decoder layer
                 grid_columns=len(terms), name="loss per decoder layer"),
        rrb.Horizontal(plot("learning rate", P.TRAIN_LR), plot("images/s", P.TRAIN_SPEED)),
        rrb.Grid(plot("val median err (°)", P.VAL_MEDIAN_DEG), plot("val AUC, accuracy", P.VAL_RATES),
                 plot("val horizon err (/H)", P.VAL_HORIZON_ERROR), plot("val loss", P.VAL_LOSS), grid_columns=2,
                 name="validation"),
        row_shares=[3, 2, 2, 4],
    )
    grid = rrb.Grid(*[image_view(name, None, None, everything=True, origin=P.val_sample_path(k))
                      for k, name in enumerate(names[:num_samples])], name="validation previews")
    texts = rrb.Horizontal(rrb.TextDocumentView(name="legend", origin=P.TRAIN_LEGEND),
                           rrb.TextDocumentView(name="preview samples: errors", origin=P.VAL_SAMPLE_ERRORS))
    right = rrb.Vertical(grid, texts, row_shares=[4, 1.3])
    return rrb.Blueprint(
        rrb.Horizontal(scalars, right, column_shares=[2, 3]) if num_samples else rrb.Horizontal(scalars, texts, column_shares=[2, 1]),
        rrb.TimePanel(timeline=P.STEP, expanded=False),
        rrb.SelectionPanel(state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
    )
