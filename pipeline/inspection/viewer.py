"""`clothgen view`: a local 3D viewer of a cache in the browser (viser: its web client ships in the wheel and works
offline). One pose is read from the HDF5 at a time, so a 5000-pose cache opens in seconds."""

from __future__ import annotations

import threading
import time

import numpy as np

from pipeline.inspection.view_data import METRICS, STATUS_METRICS, CacheView, colorize, legend_html, pose_verdict

GARMENT_RGB = (110, 170, 235)
SKINNED_RGB = (235, 170, 90)
PREDICTED_RGB = (140, 220, 140)
BODY_RGB = (205, 180, 160)
SIDE_BY_SIDE_SPACING_CM = 80.0


class Viewer:
    def __init__(self, view: CacheView, host: str = "127.0.0.1", port: int = 8080, fps: float = 8.0):
        import viser

        self.view = view
        self.fps = fps
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.server.scene.set_up_direction("+y")
        # look at the garment from the front (metres, Y-up; the character faces +Z)
        centre = 0.01 * view.static.rest_vertices.mean(axis=0)
        self.server.initial_camera.look_at = tuple(centre)
        self.server.initial_camera.position = tuple(centre + np.array([0.0, 0.15, 2.6]))
        self.server.initial_camera.up = (0.0, 1.0, 0.0)
        self.lock = threading.RLock()
        self.playing = False
        self.nodes: dict = {}
        self._build_gui()
        self.show()
        threading.Thread(target=self._player, daemon=True).start()

    # -- GUI --------------------------------------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui = self.server.gui
        v = self.view
        self.set_dd = gui.add_dropdown("pose set", options=tuple(v.sets), initial_value=v.sets[0])
        self.slider = gui.add_slider("pose", min=0, max=max(v.count(v.sets[0]) - 1, 1), step=1, initial_value=0)
        self.play = gui.add_button("play / pause")
        self.show_settled = gui.add_checkbox("settled garment", True)
        self.show_skinned = gui.add_checkbox("LBS (no delta)", False)
        self.show_predicted = gui.add_checkbox("model prediction", v.model is not None, disabled=v.model is None)
        self.show_body = gui.add_checkbox("body", True)
        self.layout = gui.add_dropdown("layout", options=("side by side", "overlaid"), initial_value="side by side")
        metrics = tuple(m for m in METRICS if m != "error" or v.model is not None)
        self.metric = gui.add_dropdown("colour", options=metrics, initial_value="none")
        self.vmax = gui.add_number("colour max", initial_value=METRICS["none"][2], min=1e-6, step=0.01)
        self.legend = gui.add_html(legend_html("none", 1.0))
        self.info = gui.add_markdown("")
        self.next_failed = gui.add_button("next failed pose")
        worst = STATUS_METRICS + (("prediction error",) if v.model is not None else ())
        self.worst_by = gui.add_dropdown("worst by", options=worst, initial_value=worst[0])
        self.jump_worst = gui.add_button("jump to worst")

        self.slider.on_update(lambda _: self.show())
        self.set_dd.on_update(lambda _: self._set_changed())
        for w in (self.show_settled, self.show_skinned, self.show_predicted, self.show_body, self.layout, self.vmax):
            w.on_update(lambda _: self.show())
        self.metric.on_update(lambda _: self._metric_changed())
        self.play.on_click(lambda _: self._toggle_play())
        self.next_failed.on_click(lambda _: self._goto_next_failed())
        self.jump_worst.on_click(lambda _: self._goto_worst())

    def _set_changed(self) -> None:
        n = self.view.count(self.set_dd.value)
        self.slider.max = max(n - 1, 1)
        self.slider.value = 0
        self.show()

    def _metric_changed(self) -> None:
        self.vmax.value = METRICS[self.metric.value][2]
        self.show()

    def _toggle_play(self) -> None:
        self.playing = not self.playing

    def _player(self) -> None:
        while True:
            time.sleep(1.0 / self.fps)
            if self.playing:
                n = self.view.count(self.set_dd.value)
                self.slider.value = (int(self.slider.value) + 1) % n

    def _goto_next_failed(self) -> None:
        ok = self.view.status_column(self.set_dd.value, "ok").astype(bool)
        failed = np.flatnonzero(~ok)
        if len(failed) == 0:
            self.server.add_notification("no failed poses", "every pose of this set passed", auto_close_seconds=3.0)
            return
        after = failed[failed > int(self.slider.value)]
        self.slider.value = int(after[0] if len(after) else failed[0])

    def _goto_worst(self) -> None:
        key = self.worst_by.value
        s = self.set_dd.value
        values = self.view.prediction_errors(s) if key == "prediction error" else self.view.status_column(s, key)
        self.slider.value = int(np.nanargmax(values))

    # -- scene ------------------------------------------------------------------------------------------------
    def _remove(self, name: str) -> None:
        h = self.nodes.pop(name, None)
        if h is not None:
            h.remove()

    def show(self) -> None:
        with self.lock:
            s, i = self.set_dd.value, min(int(self.slider.value), self.view.count(self.set_dd.value) - 1)
            pv = self.view.pose(s, i, with_body=bool(self.show_body.value))
            metric, vmax = self.metric.value, float(self.vmax.value)
            values = self.view.metric(s, pv, metric)
            dx = SIDE_BY_SIDE_SPACING_CM if self.layout.value == "side by side" else 0.0
            overlaid = dx == 0.0
            layers = [  # name, vertices, colour values, flat colour, shown, x offset, opacity
                ("settled", pv.settled, values, GARMENT_RGB, self.show_settled.value, 0.0, None),
                ("skinned", pv.skinned, None, SKINNED_RGB, self.show_skinned.value, -dx, 0.5 if overlaid else None),
            ]
            if pv.predicted is not None:
                err = values if metric == "error" else None
                layers.append(("predicted", pv.predicted, err, PREDICTED_RGB, self.show_predicted.value, dx,
                               0.5 if overlaid else None))
            bodies_done = set()
            for name, verts, vals, rgb, shown, off, opacity in layers:
                if shown:
                    self._mesh(f"/garment/{name}", verts, vals, vmax, rgb, off, opacity)
                else:
                    self._remove(f"/garment/{name}")
                body_key = f"/body/{off:+.0f}"
                if shown and self.show_body.value and body_key not in bodies_done:
                    self.nodes[body_key] = self.server.scene.add_mesh_simple(
                        body_key, 0.01 * (pv.body_vertices + [off, 0.0, 0.0]), pv.body_faces, color=BODY_RGB,
                        opacity=0.85)
                    bodies_done.add(body_key)
            for key in [k for k in self.nodes if k.startswith("/body/") and k not in bodies_done]:
                self._remove(key)
            self.legend.content = legend_html(metric, vmax)
            self.info.content = _status_markdown(s, i, pv.status, values, metric)

    def _mesh(self, name, verts, values, vmax, rgb, dx, opacity) -> None:
        import trimesh

        faces = self.view.static.faces
        v = 0.01 * (verts + [dx, 0.0, 0.0])  # cm -> m for the viewer's camera
        if values is not None:
            m = trimesh.Trimesh(v, faces, process=False)
            m.visual.vertex_colors = colorize(values, vmax)
            self.nodes[name] = self.server.scene.add_mesh_trimesh(name, m)
        else:
            self.nodes[name] = self.server.scene.add_mesh_simple(name, v, faces, color=rgb, side="double",
                                                                 opacity=opacity)


def _status_markdown(set_name: str, i: int, st: dict, values, metric: str) -> str:
    verdict = pose_verdict(st)
    verdict = verdict if verdict in ("ok", "not simulated") else f"**failed**: {verdict}"
    lines = [f"**{set_name} pose {i}**: {verdict}",
             f"converged: {bool(st.get('converged'))}, frames {int(st.get('frames', 0))} "
             f"({int(st.get('solver_steps', 0))} steps)",
             f"residual {st.get('residual_cm', 0):.4f} cm/frame",
             f"penetration {st.get('max_penetration_cm', 0):.3f} cm",
             f"strain max {st.get('max_strain', 0):.3f}, mean {st.get('mean_strain', 0):.4f}"]
    if st.get("projected_vertices", 0):  # a simulation mesh: what the delivery pushed out of the body
        lines.append(f"projected out of the body: {int(st['projected_vertices'])} vertices, deepest "
                     f"{st.get('projected_depth_cm', 0):.2f} cm before")
    if values is not None:
        label, unit, _ = METRICS[metric]
        lines.append(f"{label}: max {np.max(values):.3g} {unit}, mean {np.mean(values):.3g} {unit}")
    return "  \n".join(lines)
