"""The reading stage's report sections: the raw signals and the inventory (the appendix)."""

from __future__ import annotations

import html

import matplotlib.pyplot as plt

from ..render import Tables, figure_html, table_html

__all__ = ["inventory_section", "signals_section"]


def signals_section(tables: Tables) -> str | None:
    previews = tables.get("signal_previews")
    if previews is None or previews.empty:
        return None
    parts = ["<h2>Raw signals</h2><p>One trial per subject and session, calibrated, decimated "
             "for display.</p>"]
    for trial_id, trial in previews.groupby("trial_id", sort=False):
        keys = list(dict.fromkeys(zip(trial["computer"], trial["channel"])))
        n_rows = (len(keys) + 1) // 2
        # one time axis (only the bottom row labelled) and few y ticks: text is what costs
        fig, axes = plt.subplots(n_rows, 2, figsize=(10, 1.15 * n_rows + 0.5), squeeze=False,
                                 sharex=True)
        # Fixed margins: tight_layout on a dozen axes costs seconds per figure.
        fig.subplots_adjust(left=0.08, right=0.98, top=1 - 0.35 / (1.15 * n_rows + 0.5),
                            bottom=0.45 / (1.15 * n_rows + 0.5), hspace=0.45, wspace=0.22)
        for ax, (computer, channel) in zip(axes.ravel(), keys):
            part = trial[(trial["computer"] == computer) & (trial["channel"] == channel)]
            ax.plot(part["time_s"].to_numpy(), part["value"].to_numpy(), lw=0.6,
                    color="#1f4e79")
            label = channel if computer == "main" else f"C1 {channel}"
            ax.set_ylabel(f"{label} [{part['unit'].iloc[0]}]", fontsize=7)
            ax.tick_params(labelsize=6)
            ax.locator_params(axis="y", nbins=3)
        for ax in axes.ravel()[len(keys):]:
            ax.set_visible(False)
        for ax in axes.ravel()[len(keys) - 2:len(keys)]:    # the lowest drawn axes of each column
            ax.set_xlabel("time from first sample [s]", fontsize=7)
            ax.xaxis.set_tick_params(labelbottom=True)
        fig.suptitle(trial_id, fontsize=9)
        parts.append(f"<h3>{html.escape(trial_id)}</h3>" + figure_html(fig, trial_id))
    return "".join(parts)


def inventory_section(tables: Tables) -> str | None:
    inventory = tables.get("inventory")
    if inventory is None:
        return None
    columns = [c for c in ("trial_id", "file", "read_status", "rate_hz", "n_samples",
                           "duration_s", "channels", "c1_packets", "c1_mean_interval_ms",
                           "c1_max_interval_ms", "saturated_samples", "error")
               if c in inventory.columns]
    columns += [c for c in inventory.columns if c.startswith("r2_")]
    return "<h2>Inventory</h2>" + table_html(inventory[columns])
