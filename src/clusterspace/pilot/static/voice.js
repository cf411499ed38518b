// clusterspace pilot page: typed and spoken commands (the "Command" panel). Kept apart from
// app.js: it talks to the station through window.__pilot.send and window.__pilot.listeners.
//
// Typed text and recognized speech go to the station, which parses them with one grammar and
// answers with a read-back. The read-back is shown and spoken (the browser's own speech
// synthesis, offline); the command is applied only when the operator confirms (button, or
// saying "yes"). "stop" is the exception: the station latches the e-stop at once.
// The microphone is captured with Web Audio at 16 kHz and streamed to the station as 16-bit
// PCM chunks over the page's WebSocket; recognition runs on the station (PocketSphinx, no
// cloud service).
"use strict";
(() => {
  const $ = (id) => document.getElementById(id);
  const P = window.__pilot;
  const RATE = 16000;
  const CHUNK = 4096;  // samples per chunk sent (256 ms)
  const V = {            // exposed as window.__voice for tests
    wanted: false, listening: false, pending: null, said: [], replies: [], chunks: 0,
    ctx: null, stream: null, node: null, expiry: null,
  };
  window.__voice = V;

  function speak(text) {
    V.said.push(text);
    try {
      if (window.speechSynthesis && window.SpeechSynthesisUtterance) {
        window.speechSynthesis.cancel();
        window.speechSynthesis.speak(new SpeechSynthesisUtterance(text));
      }
    } catch (e) { /* no synthesis voice: the read-back is still shown */ }
  }

  function showPending() {
    const box = $("cmd-pending");
    if (!V.pending) { box.hidden = true; return; }
    $("cmd-readback").textContent = V.pending.readback;
    box.hidden = false;
  }

  function result(text, cls) {
    const el = $("cmd-result");
    el.textContent = text;
    el.className = "small " + (cls || "");
  }

  function onMessage(m) {
    if (m.type === "command") {
      V.replies.push(m);
      if (m.applied) {
        V.pending = null;
        result((m.kind === "stop" ? "" : "done: ") + m.readback.replace(/^done: /, ""),
               m.kind === "stop" ? "err" : "ok");
        speak(m.readback);
      } else if (m.preview) {
        V.pending = null;
        result("not applied: " + m.readback + " (" + m.why + ")", "err");
        speak("not applied: " + m.why);
      } else if (m.cancelled) {
        V.pending = null;
        result("cancelled");
        speak("cancelled");
      } else {
        V.pending = m;
        clearTimeout(V.expiry);
        V.expiry = setTimeout(() => { V.pending = null; showPending(); result("expired: say it again"); },
                              (m.timeout || 30) * 1000);
        result((m.source === "spoken" ? "heard: " : "typed: ") + m.text);
        speak(m.readback + ". Confirm?");
      }
      showPending();
    } else if (m.type === "voice") {
      V.listening = !!m.listening;
      voiceUi();
    } else if (m.type === "error" && ["command", "confirm", "voice"].includes(m.of)) {
      V.replies.push(m);
      result((m.heard ? "heard: " + m.heard + ": " : "") + m.message, "err");
      speak("not done. " + m.message.replace(/^[^:]*: /, ""));
    } else if (m.type === "init" && V.wanted) {
      P.send({ type: "voice", action: "start", rate: RATE });  // a reconnect: listen again
    }
  }
  P.listeners.push(onMessage);

  function sendTyped() {
    const text = $("cmd-text").value.trim();
    if (!text) return;
    P.send({ type: "command", text: text.slice(0, 300), source: "typed" });
  }
  function answer(accept) {
    if (!V.pending) return;
    P.send({ type: "confirm", id: V.pending.id, accept });
  }

  // ------------------------------------------------------------------ microphone
  async function startVoice() {
    V.wanted = true;
    voiceUi();
    try {
      V.stream = await navigator.mediaDevices.getUserMedia({
        audio: { channelCount: 1, echoCancellation: false, noiseSuppression: false,
                 autoGainControl: false } });
      V.ctx = new AudioContext({ sampleRate: RATE });  // Web Audio resamples the microphone
      await V.ctx.resume();
      const src = V.ctx.createMediaStreamSource(V.stream);
      V.node = V.ctx.createScriptProcessor(CHUNK, 1, 1);
      V.node.onaudioprocess = (ev) => {
        if (!V.listening || !P.ws || P.ws.readyState !== WebSocket.OPEN) return;
        const f = ev.inputBuffer.getChannelData(0);
        const pcm = new Int16Array(f.length);
        for (let i = 0; i < f.length; i++) {
          const x = Math.max(-1, Math.min(1, f[i]));
          pcm[i] = x < 0 ? x * 32768 : x * 32767;
        }
        P.ws.send(pcm.buffer);
        V.chunks++;
      };
      src.connect(V.node);
      V.node.connect(V.ctx.destination);  // a script processor runs only when connected
      P.send({ type: "voice", action: "start", rate: RATE });
    } catch (e) {
      result("microphone: " + e.message, "err");
      stopVoice();
    }
  }
  function stopVoice() {
    V.wanted = false;
    V.listening = false;
    P.send({ type: "voice", action: "stop" });
    if (V.node) V.node.disconnect();
    if (V.stream) V.stream.getTracks().forEach((t) => t.stop());
    if (V.ctx) V.ctx.close();
    V.node = V.stream = V.ctx = null;
    voiceUi();
  }
  function voiceUi() {
    const b = $("voice-listen");
    b.classList.toggle("active", V.wanted);
    b.textContent = V.wanted ? "Stop listening" : "Listen";
    $("voice-state").textContent = V.listening ? "listening: say a command"
      : V.wanted ? "starting the microphone…" : "microphone off";
  }

  $("cmd-text").addEventListener("keydown", (ev) => {
    if (ev.key === "Enter") { ev.preventDefault(); sendTyped(); }
  });
  $("cmd-send").addEventListener("click", sendTyped);
  $("cmd-confirm").addEventListener("click", () => answer(true));
  $("cmd-cancel").addEventListener("click", () => answer(false));
  $("voice-listen").addEventListener("click", () => (V.wanted ? stopVoice() : startVoice()));
  voiceUi();
})();
