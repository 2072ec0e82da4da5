// Trident dashboard: watch, command and tune the robot live. ES modules, no build step; uPlot
// (vendored, a classic script loaded before this module) draws the time series, a canvas draws
// the mechanism to scale. This entry module wires the panels up in order and logs back in with
// the token this tab kept. The layout (tabs.js): the robot on the left, the controls and the
// panels (tabs) on the right.
//
// How state flows: one object, `state` (state.js), holds the session, the robot, the latest
// stream frame, the series and the jobs. Loaders (loadRobot, loadController, loadRuns,
// loadAlarms, loadJobs, pollState) and the stream (stream.js) write it and mark it `dirty`; the
// animation frame (view.js) redraws the canvas and plots from it; the panels read it when they
// draw (the Bode and Scope panels keep their measurements and captures in their own modules,
// polled while their tab is open). Every HTTP call goes through api.js, which takes the token
// and lease from `state`.

import { setupTextSummaries } from './a11y.js';
import { useCredentials } from './api.js';
import { setupBode } from './bode.js';
import { setupController } from './controller.js';
import { $ } from './dom.js';
import { setupEvents } from './events.js';
import { setupJobs } from './jobs.js';
import { setupJog } from './jog.js';
import { setupLease } from './lease.js';
import { setupModel } from './model.js';
import { setupMotion } from './motion.js';
import { setupPlots } from './plots.js';
import { setupProgram } from './program.js';
import { setupRuns } from './runs.js';
import { setupScope } from './scope.js';
import { applyRole, login, setupSession } from './session.js';
import { state } from './state.js';
import { setupStatus, showLoopHealth } from './status.js';
import { setupStream } from './stream.js';
import { setupTabs } from './tabs.js';
import { setupTrajectory } from './trajectory.js';
import { setupView } from './view.js';

useCredentials(() => ({ token: state.token, lease: state.lease }));

// What the browser tests (tests/browser/dashboard.test.mjs) read and call on the page, as the
// classic script's globals were: the state as `app`, `$` and `showLoopHealth`
// (window.tridentView is written by view.js as it draws).
Object.assign(window, { app: state, $, showLoopHealth });

setupTabs();
setupSession();
setupLease();
setupStatus();
setupStream();
setupTextSummaries();
setupMotion();
setupJog();
setupTrajectory();
setupProgram();
setupController();
setupRuns();
setupJobs();
setupModel();
setupBode();
setupScope();
setupEvents();
setupPlots();
applyRole();
setupView();
if (state.token) login(state.token);
