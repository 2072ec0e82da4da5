// The station's panels: one tab list beside the robot (Trajectory, Gains, Drive, Model, Jobs, Runs,
// Alarms, Events, Connect — and the panels still to come), the ARIA tabs pattern (arrow keys,
// Home and End move between tabs), the open tab remembered on this browser, and the Wide
// toggle that gives a table more room while the robot stays in view. The bar's height is
// measured so that the station fills the window below it.

import { $ } from './dom.js';

const tabs = () => [...document.querySelectorAll('#tabs [role="tab"]')];

// Open the tab `name` (its `data-tab`): the others' panels are hidden.
export function showTab(name, focus = false) {
  for (const t of tabs()) {
    const on = t.dataset.tab === name;
    t.setAttribute('aria-selected', String(on));
    t.tabIndex = on ? 0 : -1;
    $(t.getAttribute('aria-controls')).hidden = !on;
    if (on && focus) t.focus();
  }
  localStorage.setItem('trident-tab', name);
  window.dispatchEvent(new CustomEvent('trident-tab', { detail: name }));
}

// The tab open now.
export const openTab = () => (tabs().find((t) => t.getAttribute('aria-selected') === 'true') || {}).dataset?.tab;

// Open the tab whose panel holds `element` (an alarm raised, a job started elsewhere).
export function revealPanelOf(element) {
  const panel = element.closest('[role="tabpanel"]');
  const tab = panel && tabs().find((t) => t.getAttribute('aria-controls') === panel.id);
  if (tab) showTab(tab.dataset.tab);
}

function setWide(on) {
  $('station').classList.toggle('wide', on);
  for (const b of document.querySelectorAll('.wide-toggle')) {
    b.setAttribute('aria-pressed', String(on));
    b.textContent = on ? 'Narrow' : 'Wide';
  }
}

export function setupTabs() {
  const list = tabs();
  for (const t of list) t.addEventListener('click', () => showTab(t.dataset.tab));
  $('tabs').addEventListener('keydown', (e) => {
    const i = list.indexOf(document.activeElement);
    if (i < 0) return;
    const to = { ArrowRight: i + 1, ArrowLeft: i - 1, Home: 0, End: list.length - 1 }[e.key];
    if (to === undefined) return;
    e.preventDefault();
    showTab(list[(to + list.length) % list.length].dataset.tab, true);
  });
  const saved = localStorage.getItem('trident-tab');
  showTab(list.some((t) => t.dataset.tab === saved) ? saved : 'trajectory');
  for (const b of document.querySelectorAll('.wide-toggle')) {
    b.addEventListener('click', () => setWide(!$('station').classList.contains('wide')));
  }
  // The station fills the window under the bar, whose height changes with its content.
  const bar = document.querySelector('.bar');
  const measure = () => document.documentElement.style.setProperty('--bar-h', `${bar.getBoundingClientRect().height}px`);
  new ResizeObserver(measure).observe(bar);
  measure();
}
