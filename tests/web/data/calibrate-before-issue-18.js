  const res = f.residuals || [];
  const resRows = res.map((r, i) => `<tr><td class="num">${i + 1}</td><td class="num">${r.run}</td><td class="num">${r.step + 1}</td>
    <td class="num">${mm(r.before_m)}</td><td class="num">${mm(r.after_m)}</td><td class="num">${mm(r.held_out_m)}</td></tr>`).join("");
  const chosen = (state.model || (state.health ? state.health.model : "")) === m.name;
  host.innerHTML = `<div class="toolbar"><h2 id="card-title">Model ${esc(m.name)}</h2>
    <tbody>${resRows}</tbody></table></div></details>`;
