// Form fields: a number read from a field (refused next to it when it is not one), and the
// server's field errors shown next to the field they name, linked for screen readers.

import { showError } from './dom.js';

// Mark `input` invalid with `message` next to it (linked by aria-describedby), or clear it.
export function setFieldError(input, message) {
  const field = input.closest('.field');
  const p = field && field.querySelector('.error');
  if (field) field.classList.toggle('invalid', !!message);
  if (p) p.textContent = message || '';
  if (message) input.setAttribute('aria-invalid', 'true');
  else input.removeAttribute('aria-invalid');
}

// A number from a field, or null with the field marked: an empty or non-numeric field is never
// sent (it was read as 0 before).
export function fieldNumber(input) {
  const raw = input.value.trim();
  const value = Number(raw);
  if (raw === '' || !Number.isFinite(value)) {
    setFieldError(input, raw === '' ? 'enter a number' : `"${raw}" is not a number`);
    return null;
  }
  return value;
}

export function clearFieldErrors(box) {
  for (const f of box.querySelectorAll('.field')) {
    f.classList.remove('invalid');
    const p = f.querySelector('.error');
    if (p) p.textContent = '';
    for (const i of f.querySelectorAll('[aria-invalid]')) i.removeAttribute('aria-invalid');
  }
}

// Show the server's error next to its field (`points[2]` → points, `gains.a1` → a1; a dotted
// name not in the box by its last part: `trigger.level` → level).
export function showFieldError(box, generalId, e) {
  clearFieldErrors(box);
  const name = (e.field || '').replace(/^gains\./, '').replace(/\[.*$/, '');
  const find = (n) => n && box.querySelector(`.field[data-field="${CSS.escape(n)}"]`);
  const field = find(name) || find(name.split('.').pop());
  if (field) {
    field.classList.add('invalid');
    field.querySelector('.error').textContent = e.message;
    const input = field.querySelector('input, textarea, select');
    if (input) input.setAttribute('aria-invalid', 'true');
    showError(generalId, null);
  } else {
    showError(generalId, e);
  }
}
