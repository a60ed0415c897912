// Drawings of the classic-control states on a canvas, from the state vector alone (the same
// observations the learner and the expert see). Each function takes the 2-D context, the canvas
// size and the state; `window.staggerDraw[environment]` is the drawing of that environment.
"use strict";

(function () {
  function clear(ctx, w, h) {
    ctx.fillStyle = "#ffffff";
    ctx.fillRect(0, 0, w, h);
  }

  // CartPole-v1: [cart position, cart velocity, pole angle (rad, 0 upright), pole angular velocity];
  // the track spans x in [-2.4, 2.4].
  function cartpole(ctx, w, h, s) {
    clear(ctx, w, h);
    const scale = w / 4.8;
    const trackY = h * 0.7;
    ctx.strokeStyle = "#5c6778";
    ctx.beginPath();
    ctx.moveTo(0, trackY);
    ctx.lineTo(w, trackY);
    ctx.stroke();
    const cx = w / 2 + s[0] * scale;
    ctx.fillStyle = "#1d2430";
    ctx.fillRect(cx - 25, trackY - 15, 50, 30);
    const len = scale * 1.0;
    ctx.strokeStyle = "#c98a3b";
    ctx.lineWidth = 8;
    ctx.beginPath();
    ctx.moveTo(cx, trackY - 15);
    ctx.lineTo(cx + len * Math.sin(s[2]), trackY - 15 - len * Math.cos(s[2]));
    ctx.stroke();
    ctx.lineWidth = 1;
  }

  // Pendulum-v1: [cos(theta), sin(theta), angular velocity]; theta = 0 is upright.
  function pendulum(ctx, w, h, s) {
    clear(ctx, w, h);
    const cx = w / 2;
    const cy = h / 2;
    const len = Math.min(w, h) * 0.4;
    const theta = Math.atan2(s[1], s[0]);
    ctx.strokeStyle = "#c13b3b";
    ctx.lineWidth = 10;
    ctx.beginPath();
    ctx.moveTo(cx, cy);
    ctx.lineTo(cx + len * Math.sin(theta), cy - len * Math.cos(theta));
    ctx.stroke();
    ctx.lineWidth = 1;
    ctx.fillStyle = "#1d2430";
    ctx.beginPath();
    ctx.arc(cx, cy, 6, 0, 2 * Math.PI);
    ctx.fill();
  }

  // Acrobot-v1: [cos t1, sin t1, cos t2, sin t2, w1, w2]; t1 = 0 hangs straight down.
  function acrobot(ctx, w, h, s) {
    clear(ctx, w, h);
    const cx = w / 2;
    const cy = h / 2;
    const len = Math.min(w, h) * 0.22;
    const t1 = Math.atan2(s[1], s[0]);
    const t2 = Math.atan2(s[3], s[2]);
    const x1 = cx + len * Math.sin(t1);
    const y1 = cy + len * Math.cos(t1);
    const x2 = x1 + len * Math.sin(t1 + t2);
    const y2 = y1 + len * Math.cos(t1 + t2);
    ctx.strokeStyle = "#5c6778";
    ctx.beginPath();
    ctx.moveTo(0, cy - len);
    ctx.lineTo(w, cy - len);
    ctx.stroke();
    ctx.strokeStyle = "#2f6fd6";
    ctx.lineWidth = 8;
    ctx.beginPath();
    ctx.moveTo(cx, cy);
    ctx.lineTo(x1, y1);
    ctx.lineTo(x2, y2);
    ctx.stroke();
    ctx.lineWidth = 1;
  }

  // MountainCarContinuous-v0: [position in [-1.2, 0.6], velocity]; the hill is sin(3x), the
  // flag at 0.45.
  function mountainCar(ctx, w, h, s) {
    clear(ctx, w, h);
    const x0 = -1.2;
    const x1 = 0.6;
    const px = (x) => ((x - x0) / (x1 - x0)) * w;
    const py = (x) => h * 0.85 - (Math.sin(3 * x) * 0.45 + 0.55) * h * 0.6;
    ctx.strokeStyle = "#5c6778";
    ctx.beginPath();
    for (let i = 0; i <= 100; i++) {
      const x = x0 + ((x1 - x0) * i) / 100;
      if (i === 0) ctx.moveTo(px(x), py(x));
      else ctx.lineTo(px(x), py(x));
    }
    ctx.stroke();
    ctx.strokeStyle = "#1d2430";
    ctx.beginPath();
    ctx.moveTo(px(0.45), py(0.45));
    ctx.lineTo(px(0.45), py(0.45) - 30);
    ctx.stroke();
    ctx.fillStyle = "#c98a3b";
    ctx.beginPath();
    ctx.arc(px(s[0]), py(s[0]) - 8, 8, 0, 2 * Math.PI);
    ctx.fill();
  }

  window.staggerDraw = {
    cartpole: cartpole,
    pendulum: pendulum,
    acrobot: acrobot,
    "mountain-car-continuous": mountainCar,
  };
})();
