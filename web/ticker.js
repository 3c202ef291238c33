// A dedicated worker's timer, for the page's control lease: browsers slow a background
// tab's own timers (to once a second, later once a minute), not a worker's, so renewals keep
// their pace while the operator looks at another tab. postMessage(ms) starts ticking every
// ms milliseconds; postMessage(0) stops.
let timer = null;
onmessage = (event) => {
  clearInterval(timer);
  timer = event.data > 0 ? setInterval(() => postMessage("tick"), event.data) : null;
};
