// The dashboard's state: one declared object that every module reads and writes (no globals).
// The session's token and lease survive a reload of the tab (sessionStorage).

// Seconds of history the live plots keep.
export const HISTORY_S = 6;

export const state = {
  // Session: the bearer token, the role it has (null: logged out), this tab's control lease.
  token: sessionStorage.getItem('trident-token') || '',
  role: null,
  lease: sessionStorage.getItem('trident-lease') || '',
  // Who holds the lease, as GET /api/state said last (null: free).
  leaseHolder: null,
  // GET /api/robot and GET /api/controller.
  robot: null,
  controller: null,
  // The stream: the last frame, its rate, the socket and its reconnection delay, frames dropped,
  // when the last frame came [ms since the epoch; 0: none yet].
  latest: null,
  rateHz: 50,
  ws: null,
  wsRetryMs: 500,
  dropped: 0,
  lastFrameMs: 0,
  // The fault's detail from its event, shown with the mode.
  faultDetail: '',
  // The mechanism view: the desired path, the actual trail; the last trajectory request loaded
  // (planned again when the robot has moved) and the version the server gave it (a job that
  // moves the robot — identification, frequency response — loads its own path over it).
  path: [],
  trail: [],
  loadedBody: null,
  loadedVersion: null,
  // The plots: their uPlot objects, the series they show, paused, zoomed or panned by hand (no
  // longer following), and the run time origin (null: none yet) with whether the robot ran.
  plots: {},
  series: null,
  paused: false,
  plotsFrozen: false,
  runT0: null,
  wasRunning: false,
  // Loop health: [time ms, overruns] over the last 10 s.
  overrunHistory: [],
  // Jog at the workspace edge: when the jog started and since when the arm stands still [ms].
  jogStartedMs: 0,
  jogStillSince: 0,
  // Long work (GET /api/jobs), newest first; the route is missing on older servers.
  jobs: [],
  // Something changed: the next animation frame redraws.
  dirty: false,
};

export const isOperator = () => state.role === 'operator';

// The lease holder's name: asked at login, remembered on this browser.
export const holderName = () => localStorage.getItem('trident-name') || 'dashboard';
