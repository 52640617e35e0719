// Where the viser 3D view is served (its own port, from /api/health), and an embeddable frame.

import { h } from "./ui.js";

export function viserUrl(health) {
  if (!health || !health.viser || !health.viser.enabled || !health.viser.port) return null;
  const host = health.viser.host;
  // A wildcard or loopback bind is reached the way this page was reached.
  const local = ["0.0.0.0", "::", "127.0.0.1", "::1", "localhost", ""].includes(host);
  const name = local ? window.location.hostname : host;
  const shown = name.includes(":") && !name.startsWith("[") ? `[${name}]` : name;
  return `${window.location.protocol}//${shown}:${health.viser.port}/`;
}

// The viser client opened on a scene: the server's initial camera for it (health.viser.cameras,
// framing that rig) passed as viser's initialCameraPosition / initialCameraLookAt URL parameters.
export function viserSceneUrl(health, scene) {
  const url = viserUrl(health);
  const cam = url && scene && health.viser.cameras ? health.viser.cameras[scene] : null;
  if (!cam) return url;
  const q = new URLSearchParams({
    initialCameraPosition: cam.position.join(","),
    initialCameraLookAt: cam.look_at.join(","),
  });
  return `${url}?${q}`;
}

// A frame holding the viser client (on ``scene``), or a note saying why there is none.
export function viserFrame(health, title, id, scene = null) {
  const url = viserSceneUrl(health, scene);
  if (!url) {
    return h("p", { class: "hint", id }, "The 3D view is disabled in this server (viser_enabled = false).");
  }
  return h("iframe", { class: "viser", src: url, title, id, loading: "lazy" });
}
