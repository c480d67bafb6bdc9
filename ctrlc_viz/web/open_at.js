// Opens Rerun's web viewer at the time named in the page's fragment, #when=TIMELINE@VALUE (the URL
// that `ctrlc view --at` and the apps' --serve print). Rerun 0.41's blueprint cannot place the time
// cursor, but the viewer's control API can: once the viewer runs, this sends it a SetTimeCursor
// request (paused), retried until the recording holds the timeline, then twice more while the
// rest of the recording arrives. window.__ctrlcOpenAt says how it went (the browser tests read it).
//
// The request is protobuf, by hand: rerun-sdk 0.41's viewer_control.proto, ViewerControlRequest
// { set_time_cursor = 6: SetTimeCursorRequest { timeline = 2: Timeline { name = 1 },
// time = 3: TimelineTime { time = 1 }, play_state = 5: PAUSED = 1 } } (pyproject pins rerun < 0.42;
// tests/test_view_command.py fails if the numbers change).
(function () {
  "use strict";
  const match = /(?:^#|&)when=([^@&]+)@(\d{1,18})(?:&|$)/.exec(window.location.hash);
  if (!match) return;
  let timeline;
  try {
    timeline = decodeURIComponent(match[1]);
  } catch (err) {
    return;  // a malformed %-escape: open as usual
  }
  const value = BigInt(match[2]);

  function varint(n) {
    n = BigInt(n);
    const out = [];
    do {
      let byte = Number(n & 0x7fn);
      n >>= 7n;
      if (n) byte |= 0x80;
      out.push(byte);
    } while (n);
    return out;
  }
  const bytesField = (num, payload) => [...varint((num << 3) | 2), ...varint(payload.length), ...payload];
  const intField = (num, v) => [...varint(num << 3), ...varint(v)];
  const request = new Uint8Array(bytesField(6, [
    ...bytesField(2, bytesField(1, [...new TextEncoder().encode(timeline)])),
    ...bytesField(3, intField(1, value)),
    ...intField(5, 1),
  ]));

  const status = (window.__ctrlcOpenAt = { timeline: timeline, value: Number(value), sent: 0, error: null, userMoved: false });
  const userMoved = () => { status.userMoved = true; };  // the user steers from now on: stop seeking
  for (const kind of ["pointerdown", "keydown", "wheel"]) window.addEventListener(kind, userMoved, { once: true, capture: true });
  let attempts = 0;
  const timer = setInterval(async () => {
    attempts += 1;
    const handle = window._handle;  // the bundled page's WebHandle
    if (attempts > 240 || status.sent >= 3 || status.userMoved) {  // 2 minutes, done, or the user took over
      clearInterval(timer);
      return;
    }
    if (!handle || typeof handle.viewer_control !== "function") return;
    try {
      await handle.viewer_control(request);
      status.sent += 1;
      status.error = null;
    } catch (err) {
      status.error = String(err);  // e.g. the recording or its timeline has not arrived yet
    }
  }, 500);
})();
